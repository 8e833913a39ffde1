"""The tools on top of the loop: run directories (experiments), metrics, figures, Monte Carlo
sweeps, video (render, gl) and the `dar` command (cli)."""
