"""Addresses for numba code: an integer address as a pointer (for numba.carray), the word
stored at an address, and calls of C functions by address. Plain numba and llvmlite, no mujoco:
the compiled laws' model functions (dar_mujoco.core.laws, core.nominal) call MuJoCo's C
functions at addresses the caller passes in, so that importing them loads no mujoco
(dar_mujoco.core.native, which finds those addresses, does).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def address(typingctx, pointer):
    """The integer address of a void pointer."""
    sig = types.intp(types.voidptr)

    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], ir.IntType(64))

    return sig, codegen


def _pointer(numba_type, llvm_type):
    """An intrinsic: an integer address as a pointer to numba_type, for numba.carray."""

    @intrinsic
    def at(typingctx, addr):
        sig = types.CPointer(numba_type)(types.intp)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], llvm_type.as_pointer())

        return sig, codegen

    return at


f64_at = _pointer(types.float64, ir.DoubleType())
i64_at = _pointer(types.int64, ir.IntType(64))
i32_at = _pointer(types.int32, ir.IntType(32))


@intrinsic
def word_at(typingctx, addr):
    """The pointer-sized word stored at the address (a pointer field of a C struct)."""
    sig = types.intp(types.intp)

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()))

    return sig, codegen


@intrinsic
def call2(typingctx, function, a, b):
    """Call the C function void f(void*, void*) at address `function` with addresses a, b
    (mj_step(m, d))."""
    sig = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fn = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


def _caller(kinds: str):
    """An intrinsic calling void f(...) at an integer address with len(kinds) integer
    arguments, each passed as kinds says: 'p' a pointer (the integer an address), 'i' a C int."""

    def typer(typingctx, function, *args):
        if len(args) != len(kinds):
            return None
        sig = types.void(types.intp, *(types.intp for _ in kinds))

        def codegen(context, builder, signature, values):
            ptr, c_int = ir.IntType(8).as_pointer(), ir.IntType(32)
            fn_type = ir.FunctionType(ir.VoidType(), [ptr if k == "p" else c_int for k in kinds])
            fn = builder.inttoptr(values[0], fn_type.as_pointer())
            cast = [
                builder.inttoptr(v, ptr) if k == "p" else builder.trunc(v, c_int)
                for k, v in zip(kinds, values[1:], strict=True)
            ]
            builder.call(fn, cast)
            return context.get_dummy_value()

        return sig, codegen

    names = ", ".join(f"a{k}" for k in range(len(kinds)))
    source = (
        f"def call_{kinds}(typingctx, function, {names}):\n    return typer(typingctx, function, {names})\n"
    )
    scope = {"typer": typer}
    exec(source, scope)  # an intrinsic's arguments are its function's own: one function per arity
    return intrinsic(scope[f"call_{kinds}"])


pp, ppp, pppp = _caller("pp"), _caller("ppp"), _caller("pppp")
ppip, ppppi, pppppi = _caller("ppip"), _caller("ppppi"), _caller("pppppi")
