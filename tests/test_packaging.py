"""Packaging: namespaced import names, every package listed, and a built wheel that works when installed."""

import ast
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MAPPED = {"method_configs": "darenerf_plugin.method_configs", "data_parsers": "darenerf_plugin.data_parsers"}


def _listed_packages() -> set[str]:
    import tomllib

    return set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_package_directory_is_listed():
    found = set()
    for init in REPO.glob("darenerf_plugin/**/__init__.py"):
        found.add(".".join(init.parent.relative_to(REPO).parts))
    for top, name in MAPPED.items():
        for init in (REPO / top).glob("**/__init__.py"):
            rel = init.parent.relative_to(REPO / top).parts
            found.add(".".join((name, *rel)))
    assert found == _listed_packages()


def test_no_module_imports_the_bare_folder_names():
    bad = []
    for py in list(REPO.glob("darenerf_plugin/**/*.py")) + list(REPO.glob("method_configs/**/*.py")) + \
            list(REPO.glob("data_parsers/**/*.py")):
        for node in ast.walk(ast.parse(py.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            if any(n.split(".")[0] in MAPPED for n in names):
                bad.append(str(py))
    assert not bad


def test_bare_names_are_not_importable_modules():
    import darenerf_plugin.data_parsers.blender  # noqa: F401
    import darenerf_plugin.method_configs.baselines  # noqa: F401

    assert "method_configs" not in sys.modules and "data_parsers" not in sys.modules


@pytest.mark.slow
def test_built_wheel_installs_and_trains(tmp_path, static_scene):
    # build from a copy: an in-tree build would leave a darenerf.egg-info in the checkout, whose (then stale)
    # entry points shadow the installed ones whenever the repo root is on sys.path
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".venv", ".git", "outputs", "*.egg-info", "build",
                                                             "__pycache__", "scenes"))
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "-w", str(dist), str(src)], check=True, capture_output=True, timeout=300)
    (wheel,) = dist.glob("darenerf-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "darenerf_plugin/method_configs/baselines.py" in names
    assert "darenerf_plugin/data_parsers/blender.py" in names
    tops = {n.split("/")[0] for n in names if not re.match(r"darenerf-[^/]*\.dist-info/", n)}
    assert tops == {"darenerf_plugin"}, tops
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, timeout=300)
    # -S: no .pth processing, so the editable install of the checkout cannot shadow the wheel
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), sysconfig.get_paths()["purelib"]]))
    script = (
        "import darenerf_plugin, sys; from darenerf_plugin import registry\n"
        f"assert darenerf_plugin.__file__.startswith({str(site)!r}), darenerf_plugin.__file__\n"
        "assert {'hexplane', 'tensorf'} <= set(registry.methods())\n"
        "from darenerf_plugin.cli.train import main\n"
        f"main(['tensorf', '--data', {str(static_scene)!r}, '--output-dir', {str(tmp_path / 'run')!r},"
        " '--max-steps', '2', '--datamanager.batch-size', '32', '--model.grid.init-voxels', '4096',"
        " '--eval-images', '1'])\n"
    )
    proc = subprocess.run([sys.executable, "-S", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "checkpoints" / "step-000000002.pt").is_file()
