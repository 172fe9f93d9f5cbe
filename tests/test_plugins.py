"""A third-party plugin package, installed in tmp_path, adds its own field and method and trains via the CLI;
a plugin that fails to import gives one warning naming it and never breaks the CLI."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PLUGIN_PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"
[project]
name = "tinyplug"
version = "0.0.1"
[project.entry-points."darenerf.methods"]
blob = "tinyplug:blob_method"
broken-method = "tinyplug_broken:nothing"
[project.entry-points."darenerf.fields"]
blob-field = "tinyplug:BlobFieldConfig"
[tool.setuptools]
py-modules = ["tinyplug", "tinyplug_broken"]
"""

PLUGIN_MODULE = '''
"""A third-party field: a small MLP over position (and time), registered without touching darenerf."""
import dataclasses
import torch
from torch import nn
from darenerf_plugin.configs.base import builds
from darenerf_plugin.fields.base import Field, FieldConfig
from darenerf_plugin.models.radiance import GridScheduleConfig, OccupancyConfig, RadianceModelConfig
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.registry import MethodSpecification


@dataclasses.dataclass
class BlobFieldConfig(FieldConfig):
    """An MLP field (third-party example)."""
    width: int = 32
    """Hidden width."""


@builds(BlobFieldConfig)
class BlobField(Field):
    def __init__(self, config, context):
        super().__init__(config, context)
        n_in = 4 if context.dynamic else 3
        self.net = nn.Sequential(nn.Linear(n_in, config.width), nn.ReLU(), nn.Linear(config.width, 4))

    def _run(self, x, t):
        return self.net(torch.cat([x, t], -1) if t is not None else x)

    def density(self, state, x, t):
        return torch.nn.functional.softplus(self._run(x, t)[:, 0])

    def color(self, state, x, t, d):
        return torch.sigmoid(self._run(x, t)[:, 1:])

    def param_groups(self):
        return {"net": list(self.parameters())}


def make(preset, scene):
    model = RadianceModelConfig(field=BlobFieldConfig(),
                                grid=GridScheduleConfig(init_voxels=16**3, final_voxels=16**3, upsample_steps=()),
                                occupancy=OccupancyConfig(update_steps=()))
    return TrainConfig(method_name="blob", max_steps=3, model=model)


blob_method = MethodSpecification(make_config=make, description="tiny MLP field from a third-party plugin")
'''


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory):
    root = tmp_path_factory.mktemp("plugin")
    src = root / "src"
    src.mkdir()
    (src / "pyproject.toml").write_text(PLUGIN_PYPROJECT)
    (src / "tinyplug.py").write_text(PLUGIN_MODULE)
    (src / "tinyplug_broken.py").write_text("raise ImportError('this plugin is broken on purpose')\n")
    site = root / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(site), str(src)], check=True, capture_output=True, timeout=300)
    return site


def _env(site):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(site) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cli(name, *args, site):
    exe = Path(sys.executable).parent / name
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, env=_env(site), timeout=600)


def test_third_party_method_trains_and_evaluates(plugin_site, static_scene, tmp_path):
    out = tmp_path / "run"
    proc = _cli("darenerf-train", "blob", "--data", static_scene, "--output-dir", out,
                "--datamanager.batch-size", "32", "--eval-images", "1", "--model.field.width", "8", site=plugin_site)
    assert proc.returncode == 0, proc.stderr
    assert '"_type": "fields/blob-field"' in (out / "config.json").read_text()
    proc = _cli("darenerf-eval", "--run", out, site=plugin_site)
    assert proc.returncode == 0, proc.stderr


def test_broken_plugin_warns_once_and_cli_still_works(plugin_site):
    proc = _cli("darenerf-list", site=plugin_site)
    assert proc.returncode == 0, proc.stderr
    assert "blob" in proc.stdout and "hexplane" in proc.stdout
    warnings = [line for line in proc.stderr.splitlines() if "broken-method" in line]
    assert len(warnings) == 1 and "failed to load" in warnings[0] and "broken on purpose" in warnings[0]
