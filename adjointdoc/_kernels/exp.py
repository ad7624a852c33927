"""``exp(-lam)`` for ``lam >= 0`` as plain arithmetic, so that a loop calling it vectorises.

The P_t sweep needs ``exp(-lambda)`` of every coverage factor, millions per
evaluation. NumPy's float64 ``exp`` has SIMD code for AVX-512 only; on an AVX2
machine it calls libm once per entry. Numba's ``math.exp`` is the same libm call,
and its vector library (Intel SVML) needs a patched LLVM that the PyPI llvmlite is
not built with. Written as below, with no call and no branch, LLVM vectorises the
loop that uses :func:`exp_neg` (measured speeds: ``docs/devnotes/kernels.md``).

Accuracy: within 1 ulp of the correctly rounded result for every normal result
(``lam <= 708.39``), within one subnormal step below that, and 0 beyond
``lam = 745.2``, where the result underflows.

Method (Cody and Waite's reduction)::

    x = -lam = k ln2 + r,   k = round(x / ln2),   |r| <= ln2 / 2,
    exp(x) = 2**k exp(r),

with ``ln2`` split into a high part of 33 bits (so ``k * LN2_HI`` is exact for
``|k| < 2**20``) and a low part, ``exp(r)`` its Taylor polynomial of degree 13
(truncation below 5e-18 relative, under ulp/40), and ``2**k`` built from its
exponent bits, in two factors so that the subnormal results come out right.
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["exp_neg"]


@intrinsic
def _bits(typingctx, x):
    """The bits of a float64 as an int64 (a bitcast: no instruction)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _from_bits(typingctx, i):
    """The float64 whose bits are the int64 ``i``."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


LOG2E = 1.4426950408889634  # 1 / ln 2
LN2_HI = 0.693145751953125  # ln 2 to 33 bits: k * LN2_HI is exact
LN2_LO = 1.4286068203094173e-06  # ln 2 - LN2_HI
#: 1.5 * 2**52: a float in [-2**51, 2**51] added to it is rounded to an integer,
#: which then sits in the low bits of the sum
SHIFTER = 6755399441055744.0
#: below this x = -lam, exp(x) < 2**-1076 rounds to 0; the clip keeps 2**k representable
X_MIN = -745.5
# Taylor coefficients 1/m!, m = 2 .. 13
_C = tuple(1.0 / math.factorial(m) for m in range(14))
C2, C3, C4, C5, C6, C7, C8, C9, C10, C11, C12, C13 = _C[2:]


# fastmath is set (contraction into FMAs only), not inherited: the reassociation a
# fastmath caller allows would fold the reduction's exact steps together
@njit(cache=True, fastmath={"contract"})
def exp_neg(lam):
    """``exp(-lam)`` of one float64 ``lam >= 0`` (see the module's notes); inlined by LLVM."""
    x = max(-lam, X_MIN)
    t = x * LOG2E + SHIFTER  # k = round(x / ln2) in the low bits of t
    k = t - SHIFTER  # exact, as a float
    r = (x - k * LN2_HI) - k * LN2_LO
    p = C13
    p = p * r + C12
    p = p * r + C11
    p = p * r + C10
    p = p * r + C9
    p = p * r + C8
    p = p * r + C7
    p = p * r + C6
    p = p * r + C5
    p = p * r + C4
    p = p * r + C3
    p = p * r + C2
    p = p * r + 1.0
    p = p * r + 1.0
    n = _bits(t) - _bits(SHIFTER)  # k as an integer
    h = n >> 1  # 2**k = 2**h 2**(k - h), both normal down to k = -1076
    return p * _from_bits((h + 1023) << 52) * _from_bits((n - h + 1023) << 52)
