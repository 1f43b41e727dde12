import os
import sys

# tests import their independent references from this folder
sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")


import pytest  # noqa: E402


@pytest.fixture
def one_torch_thread():
    """One torch thread (on a shared 2-core machine two threads were several times slower); restored after."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def run_script(monkeypatch, capsys):
    """``run_script("name.py", *args)`` runs ``scripts/name.py`` in this process as ``python scripts/name.py
    *args`` would (as ``__main__``, with its own ``sys.argv``) and returns (exit code, stdout, stderr).

    No interpreter start and no second import of torch / highway-env per call: 3-5 CPU-s each on the shared 2
    cores. The scripts' real process entry stays covered by subprocess runs (test_docs.py's console script,
    test_label_dataset.py, test_detect_scripts.py, test_ppo.py). What a script changes in the process is undone
    after the call: the signal handlers (``simvis.outputs.run_main``), its ``sys.path`` insert, the environment
    variables it sets (``OMP_NUM_THREADS``, for the next tests' subprocesses).
    """
    import runpy
    import signal
    from pathlib import Path

    scripts = Path(__file__).resolve().parents[1] / "scripts"

    def run(name: str, *args) -> tuple[int, str, str]:
        path = scripts / name
        assert path.is_file(), f"no script {path}"
        monkeypatch.setattr(sys, "argv", [str(path), *map(str, args)])
        monkeypatch.setattr(sys, "path", list(sys.path))
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        environ = dict(os.environ)
        capsys.readouterr()
        code = 0
        try:
            runpy.run_path(str(path), run_name="__main__")
        except SystemExit as e:  # as the interpreter exits: None is 0, a message goes to stderr with code 1
            if isinstance(e.code, int) or e.code is None:
                code = e.code or 0
            else:
                print(e.code, file=sys.stderr)
                code = 1
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
            for key in set(os.environ) - set(environ):
                del os.environ[key]
            os.environ.update(environ)
        out, err = capsys.readouterr()
        return code, out, err

    return run
