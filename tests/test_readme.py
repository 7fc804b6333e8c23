"""The README's Python examples run as written (with fewer repetitions), so they never rot.

The code blocks under "## Python API" are taken from README.md and executed in order in
one namespace, in a scratch working directory; the only change is the number of reruns
of the diagram-reuse example (20 -> 2). Each block's results are then checked.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def python_api_blocks() -> list[str]:
    text = README.read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)


def test_the_readme_has_the_examples_this_test_runs():
    blocks = python_api_blocks()
    assert len(blocks) == 2
    assert "solve_trajectory" in blocks[0] and "simulate_tracking" in blocks[1]
    assert "for seed in range(20):" in blocks[1]


def test_the_readme_examples_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    first, second = python_api_blocks()
    namespace: dict = {}
    exec(compile(first, "README.md (Python API, first example)", "exec"), namespace)
    assert namespace["optimum"].converged
    assert (
        namespace["lqr_log"].metrics.final_error_norm
        < namespace["lqr_log"].metrics.initial_error_norm
    )
    assert namespace["mpc_log"].extras["summary"]["fallback_count"] == 0
    for suffix in ("html", "gif", "_frames.png"):
        written = list((tmp_path / "outputs" / "mine").glob(f"lqr*{suffix}"))
        assert written and written[0].stat().st_size > 0, suffix
    shorter = second.replace("for seed in range(20):", "for seed in range(2):")
    exec(compile(shorter, "README.md (Python API, second example)", "exec"), namespace)
    log = namespace["log"]
    assert (
        np.all(np.isfinite(log.x)) and log.x.shape[1] == namespace["tracking"].reference.num_steps
    )
    # The heavier plant was the one simulated: its run differs from the nominal one.
    nominal = namespace["simulate_tracking"](
        namespace["tracking"],
        namespace["x0"],
        measurement_noise=0.002,
        noise_seed=1,
        u_bounds=(-30.0, 60.0),
    )
    assert not np.allclose(nominal.x, log.x)
    capsys.readouterr()
