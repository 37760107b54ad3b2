"""The chain benchmark refuses a step weight it cannot use before it renders or trains anything."""

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "adaptation_chain.py"


@pytest.mark.parametrize("weight", ["0", "-0.5", "1.5", "nan"])
def test_a_step_weight_outside_the_unit_interval_exits_2_naming_it(weight: str, tmp_path: Path) -> None:
    run = subprocess.run([sys.executable, str(SCRIPT), "--min-step-weight", weight, "--data", str(tmp_path / "data"),
                          "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "min_weight must be in (0, 1]" in run.stderr
    assert not (tmp_path / "data").exists() and not (tmp_path / "out").exists()
