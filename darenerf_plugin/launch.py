"""From a method name and a command line to a run config: the core every front end shares.

``darenerf-train`` parses its arguments with this module, and so do ``darenerf-report`` (one config per
variant) and the benchmarks; nothing here prints or exits (as nerfstudio's ``configs/method_configs.py`` sits
under ``scripts/train.py``). Errors are :class:`~darenerf_plugin.errors.UserError` subclasses; the CLI turns them
into one line and exit status 2.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import tyro

from darenerf_plugin import registry
from darenerf_plugin.data.dataparser import DataParserConfig
from darenerf_plugin.data.scene import SceneInfo, default_scene_info
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.configs.checks import check_config
from darenerf_plugin.errors import ConfigError, MethodSceneMismatch, RunWarning

TRAIN_PROG = "darenerf-train"


def option_value(argv: list[str], name: str) -> str | None:
    """Value of ``--name VALUE`` / ``--name=VALUE`` in ``argv`` (argv is left unchanged, for tyro)."""
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


def detect_dataparser(data: Path, name: str | None) -> tuple[str, registry.DataParserSpecification]:
    """The dataparser for a folder: the named one, or the first (by priority) whose detector accepts the folder."""
    parsers = registry.dataparsers()
    if name and name != "auto":
        if name not in parsers:
            raise ConfigError(f"unknown dataparser {name!r}; registered: {', '.join(sorted(parsers)) or 'none'}")
        return name, parsers[name]
    if not data.exists():
        raise ConfigError(f"{data}: dataset folder does not exist")
    if not data.is_dir():
        raise ConfigError(f"{data}: not a folder")
    for pname, spec in sorted(parsers.items(), key=lambda kv: -kv[1].priority):
        try:
            if spec.detect(data):
                return pname, spec
        except Exception as exc:  # a plugin's detector must not break detection for the others
            warnings.warn(f"dataparser {pname!r} detector failed on {data}: {exc}", registry.PluginWarning)
    hints = []
    for pname, spec in sorted(parsers.items(), key=lambda kv: -kv[1].priority):
        try:
            hint = spec.near_miss(data) if spec.near_miss is not None else None
        except Exception:  # a plugin's hint must not hide the error itself
            hint = None
        if hint:
            hints.append(f"{hint} ({pname})")
    why = f"; it holds {'; '.join(hints)}" if hints else ""
    raise ConfigError(f"{data}: no registered dataparser recognises this folder{why} "
                      f"(registered: {', '.join(sorted(parsers))}); name one with --format")


def scene_info(data: Path, fmt: str | None = None) -> SceneInfo:
    """The :class:`SceneInfo` of a dataset folder, read by its detected (or named) dataparser."""
    _, spec = detect_dataparser(Path(data), fmt)
    return spec.config(data=Path(data)).setup().scene_info()


def method_spec(method: str) -> registry.MethodSpecification:
    spec = registry.method(method)
    if spec is None:
        known = ", ".join(registry.names(registry.METHOD_GROUP))
        raise ConfigError(f"unknown method {method!r}; registered methods: {known}")
    return spec


def default_preset(device: str) -> str:
    """The preset of a command that names none: ``paper`` when it trains on a GPU, ``quick`` on CPU (the paper's
    schedules are hours on a GPU and days on 2 CPU cores)."""
    import torch

    return "paper" if device != "cpu" and torch.cuda.is_available() else "quick"


def dataparser_flags(parser_cfg: DataParserConfig, argv: list[str]) -> DataParserConfig:
    """``parser_cfg`` with the ``--dataparser.*`` options of ``argv`` applied (the rest of argv is ignored)."""
    prefix = "--dataparser."
    sub: list[str] = []
    taking = False
    for tok in argv:
        if tok.startswith("--"):
            taking = tok.startswith(prefix)
            if taking:
                sub.append("--" + tok[len(prefix):])
        elif taking:
            sub.append(tok)
    if not sub:
        return parser_cfg
    return tyro.cli(type(parser_cfg), default=parser_cfg, args=sub, prog=f"{TRAIN_PROG} ... --dataparser")


def build_config(method: str, argv: list[str]) -> TrainConfig:
    """Parse a training command line (everything after the method name) into a :class:`TrainConfig`.

    The dataset folder is read first (``--data``, ``--format``): the method's preset is made for that scene's
    properties (``MethodSpecification.make_config``), and tyro then applies the remaining flags over it.
    """
    spec = method_spec(method)
    data_arg = option_value(argv, "--data")
    named = option_value(argv, "--preset")
    preset = named or default_preset(option_value(argv, "--device") or "auto")
    fmt = option_value(argv, "--format")
    if preset not in ("quick", "paper"):
        raise ConfigError(f"--preset must be quick or paper, got {preset!r}")
    wants_help = any(a in ("-h", "--help") for a in argv)
    if data_arg is None and not wants_help:
        raise ConfigError("--data DIR is required (the dataset folder)")
    if data_arg is not None:
        data = Path(data_arg).expanduser().resolve()
        _, pspec = detect_dataparser(data, fmt)
        # the scene is inspected with the user's --dataparser.* flags, not the defaults: a flag such as
        # --dataparser.drop-cameras cam05 exists to get past a broken part of the dataset
        parser_cfg = dataparser_flags(pspec.config(data=data), argv)
        with warnings.catch_warnings():
            # the pipeline parses the same training split again and says each data warning then, once
            warnings.simplefilter("ignore", RunWarning)
            scene: SceneInfo = parser_cfg.setup().scene_info()
        if scene.kind not in spec.scene_kinds:
            alt = spec.alternatives.get(scene.kind)
            hint = f"; use {alt}" if alt else ""
            why = f" ({scene.kind_why})" if scene.kind_why else ""
            raise MethodSceneMismatch(f"{method} trains {'/'.join(spec.scene_kinds)} scenes but {data} is a "
                                      f"{scene.kind} scene{why}{hint}")
    else:
        data, parser_cfg, scene = Path("."), None, default_scene_info(spec.scene_kinds[-1])
    cfg = spec.make_config(preset, scene)
    cfg.preset = preset  # type: ignore[assignment]
    cfg.preset_why = ("named with --preset" if named else
                      "no --preset: paper on a GPU" if preset == "paper" else "no --preset: quick on CPU (paper on a GPU)")
    cfg.method_name = method
    cfg.data = data
    if parser_cfg is not None:
        cfg.dataparser = parser_cfg
    # CascadeSubcommandArgs: a subcommand (model.field.planes:dare) may come anywhere among the other flags, and
    # the flags of the method's own plane type select it without naming it
    description = spec.description
    if parser_cfg is None:  # --help without --data: the dataparser (and its flags) follow from the scene
        description += (f"\n\nThe --dataparser.* flags depend on the dataset's format: `{TRAIN_PROG} {method} --data "
                        f"DIR --help` lists those of DIR's (and the preset made for that scene).")
    cfg = tyro.cli(type(cfg), default=cfg, args=argv, prog=f"{TRAIN_PROG} {method}", description=description,
                   config=(tyro.conf.CascadeSubcommandArgs,))
    cfg.data = data  # the resolved folder the dataparser was detected on (tyro re-parsed the raw string)
    cfg.dataparser.data = data
    if cfg.output_dir is not None:
        cfg.output_dir = Path(cfg.output_dir).expanduser().resolve()
    check_config(cfg)  # a flag that can only produce garbage is refused before anything is read or written
    return cfg
