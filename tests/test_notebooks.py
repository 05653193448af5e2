"""The notebooks run top to bottom (at a small scale here)."""

import pathlib

import nbclient
import nbformat
import pytest

NOTEBOOKS = pathlib.Path(__file__).parents[1] / "notebooks"


@pytest.mark.parametrize(
    "name,environment",
    [
        ("quickstart.ipynb", {"SB3PS_NOTEBOOK_STEPS": "600"}),
        ("reproduce_paper.ipynb", {"SB3PS_NOTEBOOK_SCALE": "smoke", "SB3PS_NOTEBOOK_STEPS": "150"}),
    ],
)
def test_notebook_runs(tmp_path, monkeypatch, name, environment):
    for key, value in environment.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("SB3PS_NOTEBOOK_OUTPUT", str(tmp_path / "sweep"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    # Outputs are stripped in git
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code")
    nbclient.NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    if name == "reproduce_paper.ipynb":
        assert (tmp_path / "sweep" / "report" / "figure3_best.png").exists()
        assert any("image/png" in output.get("data", {}) for output in outputs)
