"""The command line itself: every command listed and loaded only when used, --version, a missing
extra named in one line, the BLAS limit of the commands that do linear algebra."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import hil_sim
from ecu_runtime.cli.main import main
from ecu_runtime.console.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "calibrations" / "lean_burn_e85.toml"
HEAVY = (
    "scipy",
    "matplotlib",
    "cvxpy",
    "pyxcp",
    "hil_sim",
    "ecu_runtime.runtime.app",
    "ecu_runtime.analysis.lmi",
)
"""What a --help must not load: each took 0.1-0.7 s to import, together 1.2-2.1 s per command."""


def python(code: str) -> subprocess.CompletedProcess[str]:
    """`code` in a fresh interpreter (nothing imported yet), from the checkout's root."""
    command = [sys.executable, "-c", code]
    return subprocess.run(command, check=False, capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_the_top_level_help_lists_every_command_with_its_help(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    listing = capsys.readouterr().out
    for command in COMMANDS:
        assert command.name in listing
        assert " ".join(command.help.split()[:4]) in " ".join(listing.split())


def test_no_help_loads_the_heavy_dependencies_of_the_commands():
    """Every command's --help (and the top level's) built in one fresh process: none of them
    imports scipy, matplotlib, cvxpy, pyxcp, the virtual engine or the runtime."""
    result = python(
        "import sys, contextlib, io\n"
        "from ecu_runtime.cli.main import main\n"
        f"for argv in [[]] + [[c] for c in {[c.name for c in COMMANDS]!r}]:\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "        main([*argv, '--help'])\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m in {HEAVY!r}))\n"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


@pytest.mark.parametrize("command", [c.name for c in COMMANDS])
def test_each_command_has_its_own_help_with_a_description(command: str, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: ecu-runtime {command}")
    description = next(c.help for c in COMMANDS if c.name == command)
    assert description[1:20] in text


def test_version_is_the_installed_distributions(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"ecu-runtime {version('ecu-runtime')}"


@pytest.mark.parametrize(
    ("missing", "argv", "extra"),
    [
        ("cvxpy", ["analyze", "--calibration", str(SHIPPED), "--rate-bound", "0.5"], "analysis"),
        ("matplotlib", ["sim", "--scenario", "steady-gasoline", "--out", "OUT"], "sim"),
        ("pyxcp", ["cal", "list", "--interface", "virtual", "--channel", "x", "--timeout", "0.1"], "cal"),
    ],
)
def test_a_command_without_its_extra_says_what_to_install_in_one_line(
    missing: str, argv: list[str], extra: str, tmp_path: Path
):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    result = python(
        f"import sys; sys.modules[{missing!r}] = None  # as if not installed\n"
        "from ecu_runtime.cli.main import main\n"
        f"sys.exit(main({argv!r}))\n"
    )
    assert result.returncode == 2
    assert result.stderr.strip() == (
        f"ecu-runtime {argv[0]}: error: needs {missing}: pip install 'ecu-runtime[{extra}]'"
    )
    assert not (tmp_path / "out").exists()


def test_the_linear_algebra_commands_run_with_one_blas_thread():
    result = python(
        "import contextlib, io, json\n"
        "from threadpoolctl import threadpool_info\n"
        "from ecu_runtime.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    main(['design', '--calibration', {str(SHIPPED)!r}])\n"
        "print(json.dumps([p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']))\n"
    )
    assert result.returncode == 0, result.stderr
    threads = json.loads(result.stdout)
    assert threads and set(threads) == {1}


def test_the_scenario_help_lists_each_shipped_scenario_on_a_line_of_its_own(capsys):
    with pytest.raises(SystemExit):
        main(["sim", "--help"])
    text = capsys.readouterr().out
    entries = [line.strip() for line in text.splitlines() if line.strip().startswith("- ")]
    assert [entry[2:].split(":")[0] for entry in entries] == hil_sim.list_scenarios()
    flowing = " ".join(text.split())
    assert "- fuel-switch-step: Fig. 3-6 (simulation): 1500 rpm, 5 bar IMEP, lean λ 1.3; the fuel" in flowing
    assert "- maf-bias-3pct: Fig. 3-9 (simulation), the MAF reads 3 % high" in flowing


def test_run_starts_without_what_its_loop_does_not_use():
    """`run` on a calibration without [knock] loads no scipy.signal (0.3-0.5 s, the knock filter's
    and once the ZOH's), plots, LMI solver, XCP master or virtual engine before its first release."""
    result = python(
        "import sys\n"
        "from ecu_runtime.cli.main import main\n"
        "status = main(['run', '--interface', 'virtual', '--channel', 'startup-imports', '--calibration',"
        f" {str(SHIPPED)!r}, '--duration', '0.05', '--log-format', 'text'])\n"
        "unused = ('scipy.signal', 'matplotlib', 'cvxpy', 'pyxcp', 'hil_sim')\n"
        "print(status, sorted(m for m in sys.modules if m in unused or m.split('.')[0] in unused[1:]))\n"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "0 []"
