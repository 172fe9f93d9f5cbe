"""``darenerf-train METHOD --data DIR [options]``: train a registered method."""

from __future__ import annotations

import sys
from pathlib import Path

import tyro

from darenerf_plugin import registry
from darenerf_plugin.cli.common import cli_errors, detect_dataparser, pop_option
from darenerf_plugin.data.scene import SceneInfo, default_scene_info
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError, MethodSceneMismatch

PROG = "darenerf-train"


def _usage() -> str:
    lines = [f"usage: {PROG} METHOD --data DIR [--output-dir DIR] [--max-steps N] [--preset paper|quick]",
             "                      [--device auto|cpu|cuda] [--seed N] [--checkpoint-every N] [--resume] ...",
             "", "Train a registered method. `darenerf-train METHOD --help` lists every option of that method.",
             "", "methods:"]
    for name, spec in registry.methods().items():
        lines.append(f"  {name:<14} {spec.description} [{'/'.join(spec.scene_kinds)}]")
    return "\n".join(lines)


def build_config(method: str, argv: list[str]) -> TrainConfig:
    """Parse a training command line into a TrainConfig (without training)."""
    spec = registry.method(method)
    if spec is None:
        known = ", ".join(registry.names(registry.METHOD_GROUP))
        raise ConfigError(f"unknown method {method!r}; registered methods: {known}")
    data_arg, _ = pop_option(argv, "--data")
    preset, _ = pop_option(argv, "--preset")
    fmt, _ = pop_option(argv, "--format")
    preset = preset or "quick"
    if preset not in ("quick", "paper"):
        raise ConfigError(f"--preset must be quick or paper, got {preset!r}")
    wants_help = any(a in ("-h", "--help") for a in argv)
    if data_arg is None and not wants_help:
        raise ConfigError("--data DIR is required (the dataset folder)")
    if data_arg is not None:
        data = Path(data_arg).expanduser().resolve()
        pname, pspec = detect_dataparser(data, fmt)
        parser_cfg = pspec.config(data=data)
        scene: SceneInfo = parser_cfg.setup().scene_info()
        if scene.kind not in spec.scene_kinds:
            alt = spec.alternatives.get(scene.kind)
            hint = f"; use {alt}" if alt else ""
            raise MethodSceneMismatch(f"{method} trains {'/'.join(spec.scene_kinds)} scenes but {data} is a "
                                      f"{scene.kind} scene{hint}")
    else:
        data, parser_cfg, scene = Path("."), None, default_scene_info(spec.scene_kinds[-1])
    cfg = spec.make_config(preset, scene)
    cfg.method_name = method
    cfg.data = data
    if parser_cfg is not None:
        cfg.dataparser = parser_cfg
    cfg = tyro.cli(type(cfg), default=cfg, args=argv, prog=f"{PROG} {method}", description=spec.description)
    cfg.data = data  # the resolved folder the dataparser was detected on (tyro re-parsed the raw string)
    cfg.dataparser.data = data
    if cfg.output_dir is not None:
        cfg.output_dir = Path(cfg.output_dir).expanduser().resolve()
    if cfg.max_steps < 1:
        raise ConfigError(f"--max-steps must be >= 1, got {cfg.max_steps}")
    if cfg.checkpoint_every < 1:
        raise ConfigError(f"--checkpoint-every must be >= 1, got {cfg.checkpoint_every}")
    return cfg


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return
    cfg = build_config(argv[0], argv[1:])
    from darenerf_plugin.engine.trainer import Trainer

    from darenerf_plugin.engine.distributed import is_main_process

    run = Trainer(cfg).train()
    if is_main_process():
        print(f"[darenerf] finished {cfg.max_steps} steps: {run}")


def entrypoint(argv: list[str] | None = None) -> None:
    with cli_errors(PROG):
        main(argv)


if __name__ == "__main__":
    entrypoint()
