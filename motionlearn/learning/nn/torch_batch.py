"""The "torch-batch" trainer (``MlpNetworkSpec.trainer``): NOT the faithful rule, a named option.

Full-batch Adam (lr = spec.learning_rate) on each joint's mean error, with the same stop rules
(one iteration = one full-batch step; error before the step, or after it with "after-epoch").
Adam's moments start fresh every call; the momentum buffers of the state are not used. torch
is imported only when this option runs. The nets are the state's own parameters as float64
tensors, computed as ``motionlearn.learning.networks.JointNet`` computes them (``F.linear``, Gaussian; a
Gaussian output neuron with ``network.output``, fitted to the targets ``train`` has scaled to [0, 1]).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from motionlearn.learning.nn.state import NetworkState, TrainReport, new_report


def _net(layers, sigma: float, gaussian: bool = False):
    params = [torch.tensor(np.ascontiguousarray(a), dtype=torch.float64, requires_grad=True) for a in layers]

    def gauss(a):
        return torch.exp(-(a * a) / (2.0 * sigma * sigma))

    def forward(x):
        W1, b1, W2, b2, W3, b3 = params
        y = F.linear(gauss(F.linear(gauss(F.linear(x, W1, b1)), W2, b2)), W3, b3)
        return gauss(y) if gaussian else y

    return params, forward


def train_torch_batch(state: NetworkState, inputs, U, targets, spec, chain) -> TrainReport:
    """Train every joint with full-batch Adam (module doc); updates ``state.params`` in place."""
    report = new_report(state.joints)
    x_base = torch.from_numpy(inputs)
    for k in range(state.joints):
        params, net = _net(state.layers(k), float(state.sigma), state.output == "gaussian")
        x = torch.cat([x_base, torch.from_numpy(U[:, :k])], dim=1) if state.structure == "dependent" else x_base
        t = torch.from_numpy(targets[:, k])
        opt = torch.optim.Adam(params, lr=spec.learning_rate)
        n = x.shape[0]
        epochs, err, converged = 0, 0.0, n == 0
        while not converged and epochs < spec.max_iterations:
            opt.zero_grad()
            loss = 0.5 * ((net(x)[:, 0] - t) ** 2).mean()
            loss.backward()
            opt.step()
            if spec.error_measure == "after-epoch":
                with torch.no_grad():
                    loss = 0.5 * ((net(x)[:, 0] - t) ** 2).mean()
            epochs += 1
            err = float(loss.detach())
            converged = err < spec.error_limit
        report.epochs[k], report.error[k], report.converged[k] = epochs, err, converged
        if chain:
            with torch.no_grad():
                y = net(x)[:, 0].numpy()
                U[:, k] = 2.0 * y - 1.0 if state.output == "gaussian" else y
        o = int(state.offsets[k])
        state.params[o : int(state.offsets[k + 1])] = np.concatenate([p.detach().numpy().reshape(-1) for p in params])
    return report
