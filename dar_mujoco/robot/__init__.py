"""The robot's model: the corrected equations (analytic, on arrays), their compiled closed chain
(chain), the paper's formulas as printed (printed), the MJCF and its loading (model), and the
check of one against the other (check). Below it: params, formulas and the compiled core."""
