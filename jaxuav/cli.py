"""The `jaxuav` command: `jaxuav train | evaluate | demo ...`, the same as `python -m
jaxuav.<command> ...`."""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "train": "train MAPPO on a config (python -m jaxuav.train)",
    "evaluate": "evaluate a trained run (python -m jaxuav.evaluate)",
    "demo": "fly the reference controller once and draw it (python -m jaxuav.demo)",
    "experiments": "run the paper's experiments, resumably (python -m jaxuav.experiments)",
    "export": "a trained policy as one ONNX or jax.export file (python -m jaxuav.export)",
    "compose": "policies trained apart as one, by regions of ω (python -m jaxuav.compose)",
    "mission": "the flown paths as MAVLink and QGroundControl missions (python -m jaxuav.mission)",
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        lines = [f"  {name:<11} {about}" for name, about in COMMANDS.items()]
        print("usage: jaxuav COMMAND [ARGS ...]   (jaxuav COMMAND --help for its options)\n\n"
              "commands:\n" + "\n".join(lines),
              file=sys.stdout if argv[:1] in ([], ["-h"], ["--help"]) else sys.stderr)
        return 0 if argv[:1] in ([], ["-h"], ["--help"]) else 2
    module = "jaxuav.experiments.__main__" if argv[0] == "experiments" else f"jaxuav.{argv[0]}"
    return importlib.import_module(module).main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
