"""The README's "From Python and Jupyter" section: every Python block run, in order, as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## From Python and Jupyter"


def python_blocks() -> list[str]:
    text = README.read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    return re.findall(r"```python\n(.*?)```", text[start : end if end > 0 else None], flags=re.S)


def test_the_section_has_blocks_for_each_task():
    blocks = "\n".join(python_blocks())
    for name in ("load_scenario", "with_overrides", "simulate", "to_dataframe", "draw_figures", "load_sweep"):
        assert name in blocks, name


def test_every_block_runs_in_order(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pandas")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for i, block in enumerate(python_blocks()):
        try:
            exec(compile(block, f"README.md block {i + 1}", "exec"), namespace)
        except Exception as exc:  # say which block broke
            raise AssertionError(f"README block {i + 1} raised {exc!r}:\n{block}") from exc
    printed = capsys.readouterr().out
    assert "my-pd ok" in printed  # the plugin's name labels its run
    assert (tmp_path / "figs" / "joints.pdf").is_file() and (tmp_path / "runs" / "dsc" / "log.npz").is_file()
    assert len(namespace["results"]) == 4 and set(namespace["results"]["status"]) == {"ok"}
