"""The floating-point environment of the float32 options: flush-to-zero on x86, nothing elsewhere.

Saturated Gaussian units make subnormal float32 products whose microcode assists cost about
twice the whole update on x86, so the float32 kernels of the x86 path set MXCSR's
flush-to-zero and denormals-are-zero bits for the kernel's duration (and restore them). The
float64 kernels (the faithful default) never touch the environment, on any path: their numbers
are the scalar kernel's everywhere. ``fp_enter(FLUSH)`` with FLUSH a literal False (every
float64 kernel, every kernel of the generic path) compiles to no code at all, so nothing x86 is
in a kernel unless the x86 path asked for it.
"""

from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686", "x86")
"""Whether this process runs on an x86 CPU (the x86 path exists only there)."""

_FTZ_DAZ = 0x8040  # MXCSR: flush-to-zero | denormals-are-zero


def _flag(t) -> bool:
    if isinstance(t, types.BooleanLiteral):
        return bool(t.literal_value)
    if isinstance(t, types.IntegerLiteral):
        return bool(t.literal_value)
    raise TypeError("fp_enter / fp_leave take a literal flag")


@intrinsic(prefer_literal=True)
def fp_enter(typingctx, flush):
    """With a literal True: MXCSR |= FTZ | DAZ (x86 only); returns the previous MXCSR (0 otherwise)."""
    on = _flag(flush)
    if on and not X86:  # pragma: no cover - the x86 path is refused before compiling elsewhere
        raise TypeError("flush-to-zero is x86-only")

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        if not on:
            return i32(0)
        i8p = ir.IntType(8).as_pointer()
        slot = cgutils.alloca_once(builder, i32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p])
        store = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.stmxcsr")
        load = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.ldmxcsr")
        builder.call(store, [builder.bitcast(slot, i8p)])
        old = builder.load(slot)
        builder.store(builder.or_(old, i32(_FTZ_DAZ)), slot)
        builder.call(load, [builder.bitcast(slot, i8p)])
        return old

    return types.int32(flush), codegen


@intrinsic(prefer_literal=True)
def fp_leave(typingctx, flush, saved):
    """Restore the MXCSR that fp_enter returned (no code unless flush is a literal True)."""
    on = _flag(flush)

    def codegen(context, builder, signature, args):
        if on:
            i8p = ir.IntType(8).as_pointer()
            slot = cgutils.alloca_once_value(builder, args[1])
            fnty = ir.FunctionType(ir.VoidType(), [i8p])
            load = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.ldmxcsr")
            builder.call(load, [builder.bitcast(slot, i8p)])
        return context.get_dummy_value()

    return types.void(flush, types.int32), codegen


def flushes(dtype, path: str) -> bool:
    """Whether kernels of this dtype on this path run with subnormals flushed (float32 on x86)."""
    return np.dtype(dtype) == np.float32 and path == "x86"
