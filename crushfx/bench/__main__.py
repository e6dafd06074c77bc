"""``python -m crushfx.bench {accuracy,stability,throughput,all}`` and the standalone ``fracture``, ``determinism``,
``contact``, ``drift``, ``headless``, ``realtime``, ``startup``, ``backend``: the speed/accuracy trade, measured.

Each subcommand prints its table. accuracy, stability, throughput, realtime, startup, backend and ``fracture --scenes``
write ``recordings/bench/<name>.json`` and a PNG plot next to it, contact, drift and headless the JSON only, determinism
and fracture without ``--scenes`` nothing. Defaults run in a few minutes on 2 cores; flags make bigger sweeps
(``--sizes``, ``--scenes``). Bodies are built with :meth:`crushfx.Simulation.from_mesh` or from configs, never by
hand.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from crushfx.bench.accuracy import ACCURACY_SCENES, SCENE_NAMES, bench_accuracy
from crushfx.bench.common import INTEGRATORS, integrators_list
from crushfx.bench.stability import bench_stability
from crushfx.bench.throughput import _throughput_child, bench_throughput
from crushfx.errors import ConfigError, MeshError, OneLineParser, at_least, first_paragraph

# Subcommands with their own argument parsers: ``python -m crushfx.bench NAME [its options]`` runs MODULE.main(rest).
STANDALONE = {
    "fracture": "crushfx.bench.fracture",  # fracture's cost against the same scene without it; split vs snap
    "determinism": "crushfx.bench.determinism",  # solver.deterministic against atomics
    "contact": "crushfx.bench.contact",  # self-contact on against off: the can, a folded sheet
    "drift": "crushfx.bench.drift",  # what makes the dragged can detect again; a rotation followed too, replayed
    "headless": "crushfx.bench.headless",  # ms per headless frame: simulate / draw / read back / encode
    "realtime": "crushfx.bench.realtime",  # real-time factor per scene and integrator, simulation and window
    "startup": "crushfx.bench.startup",  # CPU seconds before a scene plays: build, first frame, view, checkpoint
    "backend": "crushfx.bench.backend",  # a step and a detection of the contact scenes on a GPU backend (Vulkan)
}


def main(argv=None) -> int:
    """Run one subcommand; bad input (a config, a mesh, a thread count that the run refuses) is one line, exit 2."""
    try:
        return _run(sys.argv[1:] if argv is None else list(argv))
    except (ConfigError, MeshError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _sizes(text: str) -> str:
    """--sizes: a comma list of grid sides >= 2 (checked here: the child processes would fail on it)."""
    try:
        sides = [int(s) for s in text.split(",")]
    except ValueError:
        sides = []
    if not sides or min(sides) < 2:
        raise argparse.ArgumentTypeError(f"a comma list of grid sides >= 2, got {text!r}")
    return text


def _scenes(text: str) -> str:
    """--scenes (accuracy): a comma list of its scenes (checked here, not when the run reaches the name)."""
    unknown = [name for name in text.split(",") if name not in SCENE_NAMES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown scene {unknown[0]!r} (a comma list of {', '.join(SCENE_NAMES)})")
    return text


_HELP = {"accuracy": "error against wall time per integrator, dt and precision",
         "stability": "the stable region of each integrator over stiffness and dt",
         "throughput": "steps per second against size, CrushFX against hand-written Taichi", "all": "the three"}
# (the commands that take it, option, argparse keywords); "all" takes every one but the child's
_OPTIONS = (
    (("accuracy",), "--scenes", dict(type=_scenes, default=ACCURACY_SCENES,
                                          help="comma list of " + ",".join(SCENE_NAMES))),
    (("stability",), "--steps", dict(type=at_least(1), default=200, help="steps per cell")),
    (("stability",), "--bisect", dict(type=at_least(0), default=5, help="bisections of each explicit boundary")),
    (("throughput", "_child"), "--sizes", dict(type=_sizes, default="32,64,128",
                                               help="grid sides (32, 100, 316, 632: 1k-400k vertices)")),
    (("throughput",), "--grid", dict(type=at_least(0), default=0, help="only this grid side (Warp set-up: 128)")),
    (("throughput", "_child"), "--seconds", dict(type=at_least(0.01, float), default=1.0,
                                                 help="timing per case, s")),
    (("accuracy", "stability", "_child"), "--threads", dict(type=at_least(1), default=None,
                                                            help="CPU threads of accuracy and stability "
                                                                 "(default: all cores; throughput times 1 and 2)")),
    (("throughput",), "--repeats", dict(type=at_least(1), default=3, help="runs to take medians over")),
    (("_child",), "--can", dict(action="store_true", default=False, help="time can_crush too")),
    (("throughput", "_child"), "--integrators", dict(type=integrators_list, default=",".join(INTEGRATORS),
                                                     help="comma list to time")),
)


def _run(argv: list) -> int:
    if argv and argv[0] in STANDALONE:
        return importlib.import_module(STANDALONE[argv[0]]).main(argv[1:]) or 0
    p = OneLineParser(prog="python -m crushfx.bench", description=first_paragraph(__doc__),
               epilog="also: " + ", ".join(STANDALONE) + " (each with its own --help)")
    commands = ("accuracy", "stability", "throughput", "all")
    if argv and not argv[0].startswith("-") and argv[0] not in (*commands, "_child"):
        p.error(f"unknown command {argv[0]!r} (choose from {', '.join((*commands, *STANDALONE))})")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="{" + ",".join(commands) + "}")  # _child: internal
    defaults = {option.lstrip("-"): kwargs.get("default") for _, option, kwargs in _OPTIONS}
    for name in (*commands, "_child"):
        s = sub.add_parser(name, **({"help": _HELP[name]} if name in _HELP else {}))  # no help: not listed
        s.set_defaults(**defaults)  # every attribute there for every command; each takes its own options only
        for owners, option, kwargs in _OPTIONS:
            if name in owners or (name == "all" and set(owners) != {"_child"}):
                s.add_argument(option, **kwargs)
    args = p.parse_args(argv)
    if args.grid and args.grid < 2:
        p.error(f"--grid: a grid side >= 2, got {args.grid}")
    if args.cmd == "_child":
        _throughput_child(args)
        return 0
    import crushfx

    crushfx.init("cpu", threads=args.threads)
    for name, fn in (("accuracy", bench_accuracy), ("stability", bench_stability), ("throughput", bench_throughput)):
        if args.cmd in (name, "all"):
            print(f"== bench {name}")
            fn(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
