"""The one command line (issue 29, item 4): ``simvis <command>``, help on every flag, one line for a bad value.

In-process calls of the mains (``agents.cli.main`` returns the exit code); the help check reads the sources.
"""

import ast
import functools
import runpy
import sys
from pathlib import Path

import pytest

from agents import cli

REPO = Path(__file__).resolve().parents[1]
#: Where command lines are defined: every script and every module of the packages.
SOURCES = sorted([*REPO.glob("scripts/*.py"), *(p for pkg in ("simvis", "envs", "agents")
                                                  for p in (REPO / pkg).rglob("*.py"))])
#: Formatters that show each option's default (simvis.outputs.HelpFormatter is argparse's, with the description
#: kept as written).
SHOWS_DEFAULTS = {"HelpFormatter", "outputs.HelpFormatter", "argparse.ArgumentDefaultsHelpFormatter"}


@functools.cache
def _tree(path: Path) -> ast.Module | None:
    text = path.read_text()
    return ast.parse(text, filename=str(path)) if "add_argument" in text or "ArgumentParser" in text else None


def _calls(path: Path, name: str):
    tree = _tree(path)
    for node in ast.walk(tree) if tree is not None else ():
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Attribute) and f.attr == name) or (isinstance(f, ast.Name) and f.id == name):
                yield node


def test_every_flag_of_every_command_line_has_help():
    missing = []
    for path in SOURCES:
        for call in _calls(path, "add_argument"):
            if not any(k.arg == "help" for k in call.keywords):
                flag = call.args[0].value if call.args and isinstance(call.args[0], ast.Constant) else "?"
                missing.append(f"{path.relative_to(REPO)}:{call.lineno} {flag}")
    assert not missing, f"{len(missing)} flag(s) without help text:\n" + "\n".join(missing)


def test_every_parser_shows_the_defaults():
    bad = []
    for path in SOURCES:
        for call in _calls(path, "ArgumentParser"):
            fmt = next((ast.unparse(k.value) for k in call.keywords if k.arg == "formatter_class"), None)
            if fmt not in SHOWS_DEFAULTS:
                bad.append(f"{path.relative_to(REPO)}:{call.lineno} formatter_class={fmt}")
    assert not bad, "parsers that do not show the defaults:\n" + "\n".join(bad)


def test_the_help_formatter_shows_a_default():
    import argparse

    from simvis.outputs import HelpFormatter

    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description="kept\n  as written")
    ap.add_argument("--steps", type=int, default=40, help="policy steps")
    text = ap.format_help()
    assert "policy steps (default: 40)" in text and "kept\n  as written" in text


def test_the_console_script_is_declared_and_lists_every_command(capsys):
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"simvis": "agents.cli:main"}
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("demo", "study", "label", "train-ppo", "ppo-behaviour", "record-video", "calibrate", "bench",
                 "perf"):
        assert f"\n  {name} " in out, name
    assert cli.main([]) == 2
    assert cli.main(["nope"]) == 2 and "unknown command 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["demo", "study", "label", "record-video", "train-ppo", "ppo-behaviour"])
def test_each_packaged_command_has_help_with_defaults(name, capsys):
    assert cli.main([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: simvis {name}") and "(default: " in out


@pytest.mark.parametrize("argv, message", [
    (["record-video", "--steps", "-3"], "argument --steps: --steps must be an integer >= 1, got -3"),
    (["record-video", "--fps", "0"], "--fps must be a positive number, got 0"),
    (["record-video", "--config", "[1]"], "--config: expected a JSON object of env config keys"),
    (["record-video", "--config", "{bad"], "--config: not JSON"),
    (["record-video", "--out", "/proc/simvis-x/ep.gif"], "--out: cannot create the folder"),
    (["record-video", "--out", "ep.txt"], "--out: expected a .gif or .mp4 path"),
    (["train-ppo", "--env", "simvis/nope-v0"], "'simvis/nope-v0' is not a simvis env id"),
    (["train-ppo", "--steps", "0"], "--steps must be an integer >= 1, got 0"),
    (["demo", "--out", "/proc/simvis-x"], "/proc/simvis-x: cannot create the output folder"),
    (["demo", "--perceptions", "ocluded"], "perception 'ocluded' is not a perception mode"),
    (["study", "--episodes", "-1"], "--episodes must be a positive integer, got -1"),
    (["label", "--format", "kitti", "--root", "x", "--out", "a.csv", "--limit", "0"],
     "--limit must be an integer >= 1, got 0"),
    (["ppo-behaviour", "--run", "r", "--out", "o", "--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
    (["ppo-behaviour", "--run", "nope", "--out", "o"], "nope: no config.json"),
    (["perf", "nope"], "unknown benchmark 'nope'"),
    (["perf", "env", "--episodes", "-1"], "--episodes must be an integer >= 1, got -1"),  # ran 67 s, NaN JSON
    (["perf", "env", "--out", "/proc/simvis-x/b.json"], "/proc/simvis-x/b.json: cannot create its folder"),
    (["perf", "visibility", "--sizes", "0"], "--sizes must be an integer >= 1, got 0"),
])
def test_a_bad_value_is_one_line_not_a_traceback(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing is written where the tests run
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code in (1, 2) and message in err and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].count(message) == 1  # the message is the last line (usage may precede)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("config, message", [
    ('{"nope": 1}', "unknown config key 'nope'"),
    ('{"perception": "xx"}', "config key 'perception': unknown mode 'xx'"),
])
def test_a_bad_env_config_of_record_video_is_one_line(config, message, capsys, tmp_path):
    code = cli.main(["record-video", "--config", config, "--out", str(tmp_path / "ep.gif")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err and err.startswith("simvis record-video: ")
    assert not (tmp_path / "ep.gif").exists()


def test_ctrl_c_anywhere_in_a_command_is_its_one_line(monkeypatch, capsys):
    """A KeyboardInterrupt that numba wrapped in a SystemError, raised from a command's main: exit 130, the
    command's line, no traceback."""
    def numba_ctrl_c(argv):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("_numba_unpickle returned a result with an exception set") from None

    import agents.commands.label as label

    monkeypatch.setattr(label, "main", numba_ctrl_c)
    assert cli.main(["label"]) == 130
    assert capsys.readouterr().err == "interrupted before the first frame; rerun to resume\n"


def test_a_command_whose_module_is_missing_says_not_yet_available(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "bench", cli.Command("agents.study.no_such_module:main", "x"))
    assert cli.main(["bench", "--planner", "x"]) == 2
    assert capsys.readouterr().err == ("simvis bench: not yet available in this version of simvis "
                                       "(agents.study.no_such_module is missing)\n")


def test_perf_dispatches_to_the_benchmark_scripts(capsys):
    assert set(cli.PERF) == {"visibility", "env", "lidar", "detector"}
    assert all((REPO / p).is_file() for p in cli.PERF.values())
    assert cli.main(["perf", "lidar", "--help"]) == 0
    assert capsys.readouterr().out.startswith("usage: simvis perf lidar")


def test_scripts_are_thin_front_ends_over_the_same_mains():
    for script, target in (("demo.py", "agents.commands.demo:main"), ("label_dataset.py", "agents.commands.label:main"),
                           ("record_video.py", "agents.commands.record_video:main"),
                           ("train_ppo.py", "agents.commands.train_ppo:main"),
                           ("ppo_behaviour.py", "agents.commands.ppo_behaviour:main")):
        text = (REPO / "scripts" / script).read_text()
        assert f'"{target}"' in text and len(text.splitlines()) < 25, script
        name = {"demo.py": "demo", "label_dataset.py": "label", "record_video.py": "record-video",
                "train_ppo.py": "train-ppo", "ppo_behaviour.py": "ppo-behaviour"}[script]
        assert cli.COMMANDS[name].target == target


def test_simvis_ppo_behaviour_help_is_the_scripts(run_script, capsys, monkeypatch):
    """The same parser behind both: the same help, but for the program's name in the usage (whose wrapping
    follows the name's length)."""
    monkeypatch.setenv("COLUMNS", "80")  # argparse's width, whatever the terminal

    def usage_and_rest(text: str, prog: str) -> tuple[str, str]:
        usage, _, rest = text.partition("\n\n")
        assert usage.startswith(f"usage: {prog} [-h] [--run RUN] [--pool DIR [DIR ...]]"), usage
        return " ".join(usage.removeprefix(f"usage: {prog}").split()), rest

    assert cli.main(["ppo-behaviour", "--help"]) == 0
    ours = usage_and_rest(capsys.readouterr().out, "simvis ppo-behaviour")
    code, out, _ = run_script("ppo_behaviour.py", "--help")
    assert code == 0 and ours == usage_and_rest(out, "ppo_behaviour.py")
    assert "--creep-s CREEP_S" in ours[0] and "What a PPO run does that its clone does not" in ours[1]


def test_python_m_agents_study_runs_the_study_cli(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["agents.study", "--help"])
    with pytest.raises(SystemExit) as e:
        runpy.run_module("agents.study", run_name="__main__")
    assert e.value.code == 0 and "--episodes" in capsys.readouterr().out


def test_demo_refuses_a_non_empty_out_before_drawing_anything(tmp_path, monkeypatch, capsys):
    """(Its default, a new runs/demo/<UTC time>, is simvis.outputs.timestamped: test_outputs.py.)"""
    import agents.commands.demo as demo

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo, "scene_demo", lambda out: pytest.fail("the scene was drawn"))
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "summary.md").write_text("a committed result")
    assert cli.main(["demo", "--skip-study", "--out", "mine"]) == 2
    assert "mine is not empty (1 file(s), e.g. summary.md): pass --force" in capsys.readouterr().err
    assert (tmp_path / "mine" / "summary.md").read_text() == "a committed result"
