"""notebooks/policy_analysis.ipynb runs top to bottom without an error (it trains a smoke run)."""

from pathlib import Path

import nbclient
import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_policy_analysis_notebook_runs(monkeypatch):
    monkeypatch.delenv("JAXUAV_RUN_DIR", raising=False)  # train a fresh smoke run
    nb = nbformat.read(ROOT / "notebooks" / "policy_analysis.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(ROOT)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    errors = [out for cell in nb.cells if cell.cell_type == "code"
              for out in cell.get("outputs", []) if out.get("output_type") == "error"]
    assert not errors, errors
