"""The compiled core: declared data layouts, the compiled arm formulas, the control laws, the
loop's bookkeeping, the plant-side checks, MuJoCo's C library (native) and the compiled
segment that single runs and batches share. Nothing here imports the loop or the tools above.
"""
