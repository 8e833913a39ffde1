"""The compiled segment as the C function mjb_apply runs on each simulation of a batch.

Kept apart from dar_mujoco.core.segment so that single runs do not compile it.
"""

from __future__ import annotations

from numba import carray, cfunc, types

from . import native
from .layouts import CONTEXT
from .segment import run_segment

CONTEXT_SIZE = CONTEXT.size


@cfunc(types.void(types.voidptr, types.voidptr, types.int32, types.voidptr), cache=True)
def apply_segment(model_ptr, data_ptr, sim, arg):
    """mjb_apply's function: segment.run_segment for simulation `sim` with the MjData the batch
    lent it; arg is the address of the context (layouts.CONTEXT)."""
    ctx = carray(native.i64_at(native.address(arg)), (CONTEXT_SIZE,))
    run_segment(ctx, native.address(model_ptr), native.address(data_ptr), sim)


APPLY_SEGMENT = apply_segment.address  # the C function's address, for MjBatch.apply
