"""tools/experiments/hwfet_bias.py: the bias-state EKF with σ_b = 0 is the plain SocEkf, and the
bad-input contract. The tool subclasses SocEkf, so it runs from source: in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "experiments" / "hwfet_bias.py"

#: σ_b = 0 and b's initial variance 0: the extra state never moves, so every step must equal the
#: plain filter's (which takes its unrolled 2RC path; the tool loops over the states)
_SAME_AS_SOCEKF = f"""
import importlib.util, math, sys
spec = importlib.util.spec_from_file_location("hwfet_bias", {str(TOOL)!r})
tool = importlib.util.module_from_spec(spec); spec.loader.exec_module(tool)
from controller.battery.ekf import EkfSettings, SocEkf
from controller.battery.params import load_cell_parameters
p = load_cell_parameters(tool.PULSE_2RC)
s = EkfSettings(soc_process_noise=1e-6, rc_process_noise_v=1e-4, voltage_noise_v=0.02,
                initial_soc_sigma=0.2, initial_rc_sigma_v=0.02)
a = tool.BiasStateEkf(p, s, 0.8, 655.0, 0.0)
b = SocEkf(p, s, 0.8)
worst = 0.0
for k in range(3000):
    i = 2.0 * math.sin(0.01 * k) + (3.0 if (k // 200) % 2 else -1.0)
    v = 3.9 - 0.06 * i - 0.3e-4 * k
    a.step(i, v, 20.0 + 0.002 * k, 0.1)
    b.step(i, v, 20.0 + 0.002 * k, 0.1)
    worst = max(worst, abs(a.soc - b.soc), max(abs(x - y) for x, y in zip(a.x, b.x)))
assert a.b_v == 0.0, a.b_v
print(worst)
"""


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "POWERCTL_PURE_PYTHON": "1"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=120, check=False)


def test_zero_bias_noise_reproduces_the_plain_filter() -> None:
    res = _run("-c", _SAME_AS_SOCEKF)
    assert res.returncode == 0, res.stderr
    assert float(res.stdout.strip()) < 1e-12


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    for args in (["bias-state", "--tau-s", "0"],
                 ["bias-state", "--sigma-v", "nan"],
                 ["third-branch", "--out", str(tmp_path / "missing" / "p.json")],
                 ["mid-trajectory", "--params", str(tmp_path / "none.json"), "--cycle", "US06"]):
        res = _run(str(TOOL), *args)
        assert res.returncode == 2, (args, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, res.stderr)
        assert "Traceback" not in res.stderr
