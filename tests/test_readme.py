"""The README's Python example runs as written, on a real (small) dataset and a model trained on
it, so that the example cannot fall behind the API it shows."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

from typer.testing import CliRunner

from toolgrasp_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]


def _python_example() -> str:
    """The README's one ```python block (the model and the grasp evaluator from Python)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 1, f"expected one python block in README.md, found {len(blocks)}"
    return blocks[0]


def test_the_readme_python_example_predicts_and_grades_a_trial(
    small_dataset: Path, tmp_path: Path
) -> None:
    model = tmp_path / "et_box.skops"
    res = CliRunner().invoke(app, ["train", str(small_dataset), "--out", str(model)])
    assert res.exit_code == 0, res.output
    code = _python_example()
    # the example names the files `make reproduce` writes; here, the test's own
    assert code.count("datasets/d2.mcap") == 2 and code.count("models/et_box-d1.skops") == 1
    code = code.replace("datasets/d2.mcap", str(small_dataset))
    code = code.replace("models/et_box-d1.skops", str(model))
    out = io.StringIO()
    cwd = os.getcwd()
    try:
        os.chdir(ROOT)  # the example loads "configs" from the project root, as a user there
        with contextlib.redirect_stdout(out):
            exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    finally:
        os.chdir(cwd)
    text = out.getvalue()
    m = re.search(
        r"^(small/\S+/a8/\S+): s' = \[.*g\(s'\) = (\d+), graspable after: (True|False)$",
        text.replace(",\n  ", " "),
        re.M,
    )
    assert m, text
    # a real grade: the first ok a8 trial (the crayon box at the front, turned 45 deg) ends
    # graspable, and the model, trained on it, predicts a state with grasps
    assert m.group(3) == "True" and int(m.group(2)) > 0, text
