"""The compiled kernels: loops of epochs and stops around the one rule (``rule.pattern``).

Two drivers, each built for a lane count W, a dtype, fused or not, the hidden sizes (compile-time
constants for the sizes in ``SPECIALIZED``: loops unroll and offsets fold) and whether the
float32 flush-to-zero of the x86 path is on:

``make_passes`` (W = 1): the joints of one call in joint order, each over its set for epochs
  until its error is below the limit or the epoch budget is spent. Handles every option:
  "after-epoch" error (an extra pass), chaining (joint k+1 fed joint k's trained outputs) and
  output passes (``predict`` is ``max_epochs = 0``). This is *the scalar kernel*, the one every
  other kernel is tested against bit for bit.
``make_lanes`` (W > 1): a queue of jobs (one joint of one call each, its own set, epochs and
  stop) in the W lanes; a lane whose job stops takes the next queued job. One call's joints
  (``train``) or many calls' (``TrainingEngine``: other runs) fill the lanes. "during-epoch"
  error only; each job gets exactly the scalar kernel's numbers.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from numba import njit

try:
    import fcntl
except ImportError:  # pragma: no cover (not POSIX: the first calls run unlocked)
    fcntl = None  # type: ignore[assignment]

from motionlearn.learning.nn.kernels.fpenv import fp_enter, fp_leave
from motionlearn.learning.nn.kernels.rule import pattern
from motionlearn.learning.nn.kernels.vector import ERROR, vlane, vload, vstore

SPECIALIZED = {(4, 4), (6, 6), (8, 8), (10, 10)}
"""Hidden sizes compiled as constants (the source's); other sizes get a build with run-time sizes."""

SOURCE = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(Path(__file__).parent.glob("*.py")))).hexdigest()
"""A hash of the kernels' sources. numba's on-disk cache checks only the file that defines a
kernel, not the files it inlines from (the rule, the vector layer): each kernel holds this hash
as a closure value, which numba's cache key includes, so an edit of any of them recompiles."""

# pass kinds of the scalar kernel: an update epoch, an error-only pass ("after-epoch"), a pass
# writing the outputs (chaining, predict), done
_UPDATE, _EVALUATE, _OUTPUT, _DONE = 0, 1, 2, 3


def make_passes(DT, FUSED: bool, H1: int, H2: int, FLUSH: bool):
    """The scalar kernel (module doc) for dtype DT; H1 = H2 = 0: hidden sizes at run time."""
    SRC = SOURCE

    @njit(cache=True, nogil=True)
    def passes(P, V, offsets, in_features, h1_rt, h2_rt, inputs, U, targets, lr, mom, library, after_epoch,
               error_limit, max_epochs, inv_s2, chain, outputs, epochs_out, error_out, converged_out,
               gauss_out):  # fmt: skip
        """Train every joint's net in joint order; each stops on its own (error < limit or max epochs).

        P, V: the flat parameters and velocity (state layout) in dtype DT. Joint k's inputs are
        ``inputs | U[:, :k]``. With ``chain``, U[:, k] is overwritten by joint k's outputs (after
        its training) before joint k+1 runs; ``outputs`` ([n, joints], or [0, 0] for none)
        receives every joint's final outputs. ``max_epochs = 0`` trains nothing: predict. ``gauss_out``: a
        Gaussian output neuron (targets already in [0, 1]); the outputs written are then 2 y - 1, commands.
        """
        len(SRC)  # SRC in the closure: in the cache key (SOURCE's doc)
        h1 = H1 if H1 > 0 else h1_rt
        h2 = H2 if H2 > 0 else h2_rt
        n, B = inputs.shape  # B: the shared inputs (r/V_m, phi/180, and the start pose with pose inputs)
        joints = in_features.shape[0]
        use_mom = mom != 0.0
        A1, Z1, BK = np.zeros(h1, DT), np.zeros(h1, DT), np.zeros(h1, DT)
        A2, Z2, D2 = np.zeros(h2, DT), np.zeros(h2, DT), np.zeros(h2, DT)
        X = np.zeros(n * (B + joints), DT)
        t = np.zeros(n, DT)
        out = np.zeros(n)
        want_outputs = outputs.shape[0] == n and outputs.shape[1] == joints and n > 0
        saved = fp_enter(FLUSH)
        for k in range(joints):
            n_in = in_features[k]
            for p in range(n):  # contiguous rows: inputs | upstream commands
                for c in range(B):
                    X[p * n_in + c] = inputs[p, c]
                for c in range(B, n_in):
                    X[p * n_in + c] = U[p, c - B]
                if max_epochs > 0:
                    t[p] = targets[p, k]
            write_out = want_outputs or (chain and k + 1 < joints)
            o = offsets[k]
            epochs = 0
            err = DT(0.0)
            converged = n == 0
            kind = _UPDATE if (n > 0 and max_epochs > 0) else (_OUTPUT if write_out else _DONE)
            while kind != _DONE:
                total = DT(0.0)
                for p in range(n):
                    y, e = pattern(P, V, o, X, p * n_in, t, p, A1, Z1, BK, A2, Z2, D2, 1, n_in, h1, h2, lr, mom,
                                   use_mom, library, inv_s2, kind == _UPDATE, FUSED, gauss_out)  # fmt: skip
                    total += vlane(e, 0)
                    if kind == _OUTPUT:
                        out[p] = 2.0 * vlane(y, 0) - 1.0 if gauss_out else vlane(y, 0)
                if kind == _OUTPUT:
                    break
                if kind == _UPDATE:
                    epochs += 1
                    if after_epoch:
                        kind = _EVALUATE
                        continue
                err = total / DT(n)
                converged = err < error_limit
                if converged or epochs >= max_epochs:
                    kind = _OUTPUT if write_out else _DONE
                else:
                    kind = _UPDATE
            epochs_out[k], error_out[k], converged_out[k] = epochs, err, converged
            if chain and k + 1 < joints:
                U[:, k] = out
            if want_outputs:
                outputs[:, k] = out
        fp_leave(FLUSH, saved)

    return passes


def make_lanes(W: int, DT, FUSED: bool, H1: int, H2: int, FLUSH: bool, NINC: int):
    """The job-lanes kernel (module doc) for W lanes of dtype DT; H1 = H2 = 0: sizes at run time,
    NINC = 0: the input width at run time."""
    SRC = SOURCE

    @njit(cache=True, nogil=True)
    def lanes(PL, VL, JP, JV, XJ, TJ, job_row, job_n, queue, head, NIN_rt, h1_rt, h2_rt, lr, mom, library,
              error_limit, max_epochs, inv_s2, lane_job, lane_p, lane_epochs, TOT, XL, TL,
              job_epochs, job_error, job_converged, finished, drain, steps, gauss_out):  # fmt: skip
        """Train the lanes' jobs, refilling lanes from ``queue[head:]``, until a job stops (then
        refill and return) or, with ``drain``, until no job is left. ``steps[0]`` counts the
        kernel's pattern steps, ``steps[1]`` the lanes a job used in them (lane use = [1] / ([0] W)).

        Job j: its padded parameters and velocity at JP/JV[j * S : (j + 1) * S] (S = the joint
        size for NIN inputs), its set at rows job_row[j] ... of XJ ([row, NIN]) and TJ. Returns
        (new head of the queue, number of jobs stopped: their ids in finished[:count]). ``gauss_out``: a
        Gaussian output neuron (TJ already in [0, 1]).
        """
        len(SRC)  # SRC in the closure: in the cache key (SOURCE's doc)
        h1 = H1 if H1 > 0 else h1_rt
        h2 = H2 if H2 > 0 else h2_rt
        NIN = NINC if NINC > 0 else NIN_rt
        S = h1 * NIN + h1 + h2 * h1 + h2 + h2 + 1
        use_mom = mom != 0.0
        A1, Z1, BK = np.zeros(h1 * W, DT), np.zeros(h1 * W, DT), np.zeros(h1 * W, DT)
        A2, Z2, D2 = np.zeros(h2 * W, DT), np.zeros(h2 * W, DT), np.zeros(h2 * W, DT)
        count = 0
        saved = fp_enter(FLUSH)
        while True:
            active = 0
            for lane in range(W):  # fill free lanes from the queue
                if lane_job[lane] < 0 and head < queue.shape[0]:
                    job = queue[head]
                    head += 1
                    for q in range(S):
                        PL[q * W + lane] = JP[job * S + q]
                        VL[q * W + lane] = JV[job * S + q]
                    lane_job[lane] = job
                    lane_p[lane] = 0
                    lane_epochs[lane] = 0
                    TOT[lane] = 0.0
                if lane_job[lane] >= 0:
                    active += 1
            if active == 0 or (count > 0 and not drain):
                fp_leave(FLUSH, saved)
                return head, count
            stopped = count
            while count == stopped:  # run until a job stops
                steps[0] += 1
                for lane in range(W):  # this step's pattern of every lane
                    job = lane_job[lane]
                    if job >= 0:
                        steps[1] += 1
                        row = job_row[job] + lane_p[lane]
                        for c in range(NIN):
                            XL[c * W + lane] = XJ[row * NIN + c]
                        TL[lane] = TJ[row]
                    else:
                        for c in range(NIN):
                            XL[c * W + lane] = 0.0
                        TL[lane] = 0.0
                y, e = pattern(PL, VL, 0, XL, 0, TL, 0, A1, Z1, BK, A2, Z2, D2, W, NIN, h1, h2, lr, mom, use_mom,
                               library, inv_s2, True, FUSED, gauss_out)  # fmt: skip
                vstore(TOT, 0, vload(TOT, 0, W, ERROR) + e, ERROR)
                for lane in range(W):  # epoch ends and stops, lane by lane
                    job = lane_job[lane]
                    if job < 0:
                        continue
                    lane_p[lane] += 1
                    if lane_p[lane] < job_n[job]:
                        continue
                    lane_epochs[lane] += 1
                    err = TOT[lane] / DT(job_n[job])
                    converged = err < error_limit
                    if converged or lane_epochs[lane] >= max_epochs:
                        for q in range(S):
                            JP[job * S + q] = PL[q * W + lane]
                            JV[job * S + q] = VL[q * W + lane]
                        job_epochs[job] = lane_epochs[lane]
                        job_error[job] = err
                        job_converged[job] = converged
                        finished[count] = job
                        count += 1
                        lane_job[lane] = -1
                    else:
                        lane_p[lane] = 0
                        TOT[lane] = 0.0

    return lanes


_BUILT: dict = {}


class _FirstCallLocked:
    """A kernel whose first call (where numba compiles it, or loads it from its on-disk cache) holds an
    inter-process lock for its key: numba has none, so processes that start together on a cold cache (the
    test suite's workers, a service's Ray workers) each compiled every kernel themselves, 5-6 s of CPU a
    kernel where loading the one saved takes 0.5 (docs/benchmarks.md). The one that takes the lock first
    compiles and saves; the others then load what it saved. The numbers are the same either way; without
    a usable lock file the call runs unlocked."""

    def __init__(self, fn, key: tuple):
        self.fn, self.name, self.ready = fn, hashlib.sha256(repr((SOURCE, key)).encode()).hexdigest()[:24], False
        self._guard = threading.Lock()

    def __call__(self, *args):
        if self.ready:
            return self.fn(*args)
        with self._guard, _compile_lock(self.name):
            out = self.fn(*args)
            self.ready = True
        return out


LOCK_WAIT_SECONDS = 300.0
"""At most this long a first call waits for another process's compile of its kernel."""


@contextmanager
def _compile_lock(name: str):
    if fcntl is None:  # pragma: no cover
        yield
        return
    try:  # the user's own folder: nobody else's lock can hold a kernel back
        folder = Path(tempfile.gettempdir()) / f"motionlearn-kernel-locks-{os.getuid()}"
        folder.mkdir(mode=0o700, exist_ok=True)
        if folder.stat().st_uid != os.getuid():
            raise OSError("not the user's folder")
        handle = open(folder / f"{name}.lock", "a")
    except OSError:
        yield
        return
    with handle:
        deadline = time.monotonic() + LOCK_WAIT_SECONDS
        while True:  # a compile takes seconds; past the deadline the call compiles unlocked
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            except OSError:
                break
        yield  # the lock goes with the file's closing (and with the process)


def kernel(kind: str, lanes: int, dtype, fused: bool, hidden: tuple[int, int], flush: bool, inputs: int = 0):
    """The compiled kernel ("passes": one lane; "lanes": ``lanes`` lanes, jobs of ``inputs``
    inputs), built once per process; its first call under ``_FirstCallLocked``'s lock."""
    sizes = tuple(int(h) for h in hidden)
    special = sizes in SPECIALIZED
    key = (kind, int(lanes), np.dtype(dtype).name, bool(fused), sizes if special else (0, 0), bool(flush),
           int(inputs) if special and kind == "lanes" else 0)  # fmt: skip
    fn = _BUILT.get(key)
    if fn is None:
        DT = np.dtype(dtype).type
        if kind == "passes":
            fn = make_passes(DT, bool(fused), *key[4], bool(flush))
        else:
            fn = make_lanes(int(lanes), DT, bool(fused), *key[4], bool(flush), key[6])
        fn = _BUILT[key] = _FirstCallLocked(fn, key)
    return fn
