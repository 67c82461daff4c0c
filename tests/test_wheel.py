"""The installed toolkit alone: a wheel built from this tree, installed into a fresh virtual environment and run
from another folder, tracks, imports, reads its bundled scenarios, and holds none of the lab.

The wheel is built without build isolation and installed without its dependencies, so nothing is downloaded:
the fresh environment sees the dependencies of the one running the tests (``.pth`` lines naming its
site-packages, whose own ``.pth`` files, such as an editable install's, are not run) and the wheel's packages
in its own site-packages.  About 20 s.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what a wheel is built from (the rest of the checkout, the lab included, is not in it)
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "mpc", "dp")
#: the lab's modules as they were inside the product, and the lab itself: none may be installed
LAB_MODULES = ("lab", "mpc.results", "dp.results", "dp.shield_study", "benchmarks")


def _builder_missing() -> str | None:
    for module in ("setuptools", "wheel"):
        if importlib.util.find_spec(module) is None:
            return f"{module} is not installed (the test extra has it): the wheel cannot be built offline"
    return None


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(python, bin folder, wheel)``: a fresh venv with the wheel built from this tree installed."""
    if why := _builder_missing():
        pytest.skip(why)
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy2)(ROOT / name, src / name)
    for cache in src.rglob("__pycache__"):
        shutil.rmtree(cache)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    build = subprocess.run(
        [*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(root / "dist")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (wheel,) = (root / "dist").glob("mpc_track-*.whl")
    env = root / "venv"
    venv.create(env, with_pip=False)
    python = env / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    paths = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True
    )
    deps = [sysconfig.get_paths()["purelib"], *(p for p in sys.path if "site-packages" in p and Path(p).is_dir())]
    Path(paths.stdout.strip(), "_deps_of_the_test_env.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    install = subprocess.run(
        # --ignore-installed: the test env's own install of the toolkit (a regular one in CI) is seen through the
        # .pth line, and pip would otherwise call the wheel installed already and leave the fresh env without it
        [*pip, "--python", str(python), "install", "--no-deps", "--no-index", "--ignore-installed", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stdout[-2000:] + install.stderr[-2000:]
    return python, python.parent, wheel


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_the_wheel_holds_the_toolkit_and_its_scenarios_and_no_lab(installed):
    _, _, wheel = installed
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"mpc", "dp"}
    assert "mpc/scenarios/corner.toml" in names and "mpc/scenarios/gpi/s_curve.toml" in names
    assert not [n for n in names if n.startswith(("mpc/results/", "dp/results.py", "dp/shield_study.py"))]


@pytest.mark.slow
def test_the_installed_toolkit_runs_from_another_folder(installed, tmp_path):
    python, bin_dir, _ = installed
    run = _run([str(bin_dir / "mpc-track"), "run", "--steps", "5"], tmp_path)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "final_error" in run.stdout
    bundled = _run(
        [str(bin_dir / "mpc-track"), "run", "--solver", "baseline", "--steps", "3", "--scenario", "corner"], tmp_path
    )
    assert bundled.returncode == 0 and "'corner'" in bundled.stdout, bundled.stderr[-2000:]
    code = (
        "import importlib.util, json, mpc, dp, dp.plugin\n"
        f"lab = [m for m in {LAB_MODULES!r} if importlib.util.find_spec(m) is not None]\n"
        "print(json.dumps({'mpc': mpc.__file__, 'dp': dp.__file__, 'lab': lab}))\n"
    )
    probe = _run([str(python), "-c", code], tmp_path)
    assert probe.returncode == 0, probe.stderr[-2000:]
    found = json.loads(probe.stdout.strip().splitlines()[-1])
    env = python.parent.parent.resolve()
    assert Path(found["mpc"]).resolve().is_relative_to(env) and Path(found["dp"]).resolve().is_relative_to(env)
    assert found["lab"] == []


@pytest.mark.slow
def test_the_installed_results_command_says_where_the_page_is_made(installed, tmp_path):
    _, bin_dir, _ = installed
    out = _run([str(bin_dir / "mpc-track"), "results", "--out", "page"], tmp_path)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "python -m lab results" in out.stderr and not (tmp_path / "page").exists()
