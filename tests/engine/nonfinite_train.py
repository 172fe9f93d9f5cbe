"""``darenerf-train`` with NaN losses at chosen steps, for the tests of the non-finite guard.

Usage: ``python nonfinite_train.py STEP [STEP ...] -- METHOD --data DIR [darenerf-train flags]``. The steps are
a test hook of :class:`TrainConfig` (``inject_nonfinite_steps``), deliberately not a command-line flag.
"""

import sys

from darenerf_plugin.cli import train as train_cli


def main(argv: list[str]) -> None:
    split = argv.index("--")
    steps = tuple(int(s) for s in argv[:split])
    build = train_cli.build_config

    def build_with_nan_steps(method: str, args: list[str]):
        cfg = build(method, args)
        cfg.inject_nonfinite_steps = steps
        return cfg

    train_cli.build_config = build_with_nan_steps
    train_cli.entrypoint(argv[split + 1:])


if __name__ == "__main__":
    main(sys.argv[1:])
