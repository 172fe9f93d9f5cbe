"""``darenerf-train METHOD --data DIR [options]``: train a registered method."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from darenerf_plugin import registry
from darenerf_plugin.cli.common import cli_errors
from darenerf_plugin.launch import TRAIN_PROG as PROG
from darenerf_plugin.launch import build_config

if TYPE_CHECKING:
    from darenerf_plugin.engine.trainer import Trainer


def _usage() -> str:
    lines = [f"usage: {PROG} METHOD --data DIR [--output-dir DIR] [--max-steps N] [--preset paper|quick]",
             "                      [--device auto|cpu|cuda] [--seed N] [--checkpoint-every N] [--resume]",
             "                      [--viewer [--viewer-port P]] ...",
             "", "Train a registered method. `darenerf-train METHOD --help` lists every option of that method.",
             "", "methods:"]
    for name, spec in registry.methods().items():
        lines.append(f"  {name:<14} {spec.description} [{'/'.join(spec.scene_kinds)}]")
    return "\n".join(lines)


def _finished(trainer: Trainer, run: Path) -> str:
    steps = trainer.config.max_steps
    if trainer.already_finished:
        return f"[darenerf] the run had already finished its {steps} steps (nothing trained, nothing rewritten): {run}"
    return f"[darenerf] finished {steps} steps: {run}"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return
    cfg = build_config(argv[0], argv[1:])
    from darenerf_plugin.engine.distributed import is_main_process
    from darenerf_plugin.engine.trainer import Trainer

    if cfg.viewer:
        from darenerf_plugin.viewer.server import import_viser

        import_viser()  # a missing viewer extra stops before the run folder is made
    trainer = Trainer(cfg)
    if not (cfg.viewer and is_main_process()):  # under torchrun the first process serves the viewer
        run = trainer.train()
        if is_main_process():
            print(_finished(trainer, run))
        return
    from darenerf_plugin.viewer.training import training_viewer

    with training_viewer(trainer) as viewer:
        run = trainer.train()
        print(_finished(trainer, run))
        viewer.linger()


def entrypoint(argv: list[str] | None = None) -> None:
    with cli_errors(PROG):
        main(argv)


if __name__ == "__main__":
    entrypoint()
