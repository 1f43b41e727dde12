"""A user's own ``envs`` or ``agents`` folder hiding simvis's: said in one line, naming the file and the rename.

Each case writes the user's folder into a temporary directory; the subprocess runs Python from there, as a user
would (its folder first on ``sys.path``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from simvis.packages import ShadowedPackageWarning, own_location, shadowing

ROOT = Path(__file__).resolve().parents[1]


def user_folder(tmp_path: Path, name: str) -> Path:
    pkg = tmp_path / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text("MINE = True\n")
    return pkg / "__init__.py"


def test_simvis_own_packages_are_not_shadowed():
    assert shadowing("envs") is None and shadowing("agents") is None
    assert shadowing("envs", path=[str(ROOT)]) is None
    assert own_location("envs") == ROOT / "envs"


@pytest.mark.parametrize("name", ["envs", "agents"])
def test_a_user_folder_first_on_the_path_is_named_with_the_rename(tmp_path, name):
    init = user_folder(tmp_path, name)
    line = shadowing(name, path=[str(tmp_path), str(ROOT)])
    assert line == (f"simvis: {init} shadows simvis's own '{name}' package ({ROOT / name}); rename your folder "
                    f"(e.g. to {tmp_path / ('my_' + name)}) or run Python from another folder")
    assert shadowing(name, path=[str(ROOT), str(tmp_path)]) is None  # after simvis's on the path: no harm


def test_a_user_module_file_is_named_too(tmp_path):
    (tmp_path / "envs.py").write_text("")
    line = shadowing("envs", path=[str(tmp_path), str(ROOT)])
    assert line is not None and line.startswith(f"simvis: {tmp_path / 'envs.py'} shadows") and "my_envs.py" in line


def test_a_folder_without_init_does_not_shadow(tmp_path):
    (tmp_path / "envs").mkdir()  # a namespace portion: a regular package anywhere on the path wins over it
    assert shadowing("envs", path=[str(tmp_path), str(ROOT)]) is None


def test_agents_refuses_to_import_over_a_users_envs(tmp_path):
    init = user_folder(tmp_path, "envs")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # simvis from the clone, after the user's folder ('' first)
    proc = subprocess.run([sys.executable, "-c", "import agents"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last == (f"ImportError: simvis: {init} shadows simvis's own 'envs' package ({ROOT / 'envs'}); rename "
                    f"your folder (e.g. to {tmp_path / 'my_envs'}) or run Python from another folder")


def test_envs_warns_when_it_registers_under_a_users_agents(tmp_path, monkeypatch):
    import envs

    init = user_folder(tmp_path, "agents")
    monkeypatch.delitem(sys.modules, "agents", raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(ShadowedPackageWarning, match=f"^simvis: {init} shadows simvis's own 'agents' package"):
        envs.warn_if_shadowed("agents")
    assert "\n" not in shadowing("agents")


def test_an_unknown_package_name_is_refused():
    with pytest.raises(ValueError, match="'simvis' is not one of simvis's top-level packages"):
        shadowing("simvis")


@pytest.mark.slow
def test_importing_envs_under_a_users_agents_says_so_in_one_line(tmp_path):
    init = user_folder(tmp_path, "agents")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", "import envs, gymnasium as gym; gym.spec('simvis/highway-v0')"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if "shadows" in ln]
    assert len(lines) == 1 and f"ShadowedPackageWarning: simvis: {init} shadows simvis's own 'agents'" in lines[0]
