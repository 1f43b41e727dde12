"""simvis installs where the user works: package data, py.typed, one version, a wheel that runs outside the repo.

The fast tests check the declarations and that ``importlib.resources`` finds each shipped file; the slow one builds
the wheel, installs it into a fresh venv (the dependencies come from this test venv, no network) and runs
``gym.make`` under every perception mode from a folder outside the repository.
"""

from __future__ import annotations

import fnmatch
import importlib.metadata
import importlib.resources
import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
import tomllib

import simvis
import simvis.data

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
PACKAGES = ("simvis", "envs", "agents")


def test_every_shipped_file_is_declared_package_data_and_found_by_importlib_resources():
    declared = PYPROJECT["tool"]["setuptools"]["package-data"]["simvis"]
    for name in simvis.data.SHIPPED:
        assert any(fnmatch.fnmatch(f"data/{name}", g) for g in declared), f"pyproject.toml: no glob ships data/{name}"
        res = importlib.resources.files("simvis.data") / name
        assert res.is_file(), res
        assert simvis.data.shipped_path(name) == Path(os.fspath(res))
    # the files are the real ones: a torch checkpoint (a zip) of the detector's size, a JSON calibration
    assert zipfile.is_zipfile(simvis.data.detector_path())
    assert 1e6 < simvis.data.detector_path().stat().st_size < 5e6
    assert {"recall", "visibility_edges"} <= set(json.loads(simvis.data.calibration_path().read_text()))


def test_every_file_in_simvis_data_is_a_shipped_one():
    # a model or table dropped into simvis/data is either registered in simvis.data.SHIPPED (and so in the wheel) or
    # does not belong there
    files = sorted(p.name for p in (ROOT / "simvis" / "data").iterdir() if p.is_file() and p.suffix != ".py")
    assert files == sorted(simvis.data.SHIPPED)


def test_the_perception_modes_default_to_the_package_data():
    from envs.calibrated import SHIPPED_CALIBRATION
    from envs.detector_perception import SHIPPED_MODEL

    assert SHIPPED_MODEL == simvis.data.detector_path() and SHIPPED_MODEL.is_file()
    assert SHIPPED_CALIBRATION == simvis.data.calibration_path() and SHIPPED_CALIBRATION.is_file()
    assert not (ROOT / "models" / "detector.pt").exists(), "the default model lives in simvis/data only"


def test_an_unknown_shipped_name_is_refused_by_name():
    with pytest.raises(ValueError, match="'nope.pt' is not a shipped file"):
        simvis.data.shipped_path("nope.pt")


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_is_typed(package):
    assert (ROOT / package / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"][package]


def test_the_version_has_one_place():
    assert simvis.__version__ == PYPROJECT["project"]["version"] == importlib.metadata.version("simvis")
    # no second literal copy of it in the package
    assert f'__version__ = "{simvis.__version__}"' not in (ROOT / "simvis" / "__init__.py").read_text()


# ------------------------------------------------------------------------------------------------ the wheel

SMOKE = r"""
import json, sys
from pathlib import Path
import gymnasium as gym
import simvis, envs, agents, envs.detector_perception  # noqa: F401
out = {"simvis": simvis.__file__, "envs": envs.__file__, "agents": agents.__file__, "version": simvis.__version__,
       "typed": (Path(simvis.__file__).parent / "py.typed").is_file(), "modes": {}}
for mode in envs.available_perceptions():
    env = gym.make("simvis/highway-fast-v0", config={"perception": mode})
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(1)
    out["modes"][mode] = [list(obs.shape), float(reward)]
    env.close()
print(json.dumps(out))
"""


def build_wheel(dist: Path) -> Path:
    """The wheel of this checkout, built with this venv's setuptools (no build isolation: no network)."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(dist)], check=True, capture_output=True, text=True, timeout=300)
    (wheel,) = dist.glob("simvis-*.whl")
    return wheel


@pytest.mark.slow
def test_the_wheel_runs_every_perception_mode_outside_the_repository(tmp_path):
    wheel = build_wheel(tmp_path / "dist")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in simvis.data.SHIPPED:
        assert f"simvis/data/{name}" in names
    assert {f"{p}/py.typed" for p in PACKAGES} <= names
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q",
                    str(wheel)], check=True, capture_output=True, text=True, timeout=300)
    # the dependencies: this venv's site-packages as a plain path line, after the fresh venv's own (the .pth files
    # there, the editable install's finder among them, are not run: the repository stays out of sys.path)
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True).strip())
    (site / "deps-from-the-test-venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "user-project"  # a folder of the user's, far from the clone
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run([str(py), "-c", SMOKE], cwd=work, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for pkg in PACKAGES:
        assert Path(out[pkg]).resolve().is_relative_to(venv.resolve()), (pkg, out[pkg])  # the wheel's, not the clone's
    assert out["version"] == PYPROJECT["project"]["version"] and out["typed"]
    assert set(out["modes"]) >= {"oracle", "occluded", "calibrated", "detector"}


# ------------------------------------------------------------------------------------------ the extras

def test_the_parquet_extra_brings_a_numpy_that_pyarrow_26_imports_with():
    extra = PYPROJECT["project"]["optional-dependencies"]["parquet"]
    assert "numpy>=2" in extra and any(r.startswith("pyarrow>=") for r in extra)
    assert not PYPROJECT["project"]["optional-dependencies"]["nuscenes"]  # the tables are read without the devkit


def test_a_pyarrow_that_fails_to_import_shows_its_own_error(tmp_path, monkeypatch):
    from simvis.datasets.table import out_format

    fake = tmp_path / "pyarrow"  # what pyarrow 26 does beside numpy 1.26
    fake.mkdir()
    (fake / "__init__.py").write_text('raise ImportError("pyarrow requires NumPy 2.0 or newer, found 1.26.4")\n')
    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ValueError, match=r"x.parquet: writing Parquet needs pyarrow, which is installed but does not "
                                         r"import: pyarrow requires NumPy 2.0 or newer, found 1.26.4 \(pip install "):
        out_format(tmp_path / "x.parquet")
    (fake / "__init__.py").unlink()
    fake.rmdir()
    class NotInstalled:  # what the import system raises where no pyarrow is installed
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "pyarrow":
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    monkeypatch.setattr(sys, "meta_path", [NotInstalled(), *sys.meta_path])
    with pytest.raises(ValueError, match=r"writing Parquet needs pyarrow, which is not installed \(pip install "
                                         r"'simvis\[parquet\]'\)"):
        out_format(tmp_path / "x.parquet")
