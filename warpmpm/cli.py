"""The ``warpmpm`` command line.

::

    warpmpm [options]            # = warpmpm run cantilever [options]: the default example
    warpmpm list                 # the examples, one line each
    warpmpm fields               # the output fields, one line each
    warpmpm run EXAMPLE [options]
    warpmpm run path/to/scene.py [options]   # a scene file: setup(args) returning a Setup

``run`` options shared by every example: ``--device`` (default ``cuda:0`` when present,
else ``cpu``), ``--precision`` (``float64``), ``--scheme`` (the example's), ``--steps N`` or
``--periods P`` (the example's characteristic period), ``--out DIR`` (``warpmpm-out``;
results go to ``DIR/EXAMPLE/``), ``--frames``, ``--field``, ``--component``,
``--deform-scale``, ``--fps``, ``--no-vtk``, ``--no-animation``, ``--no-pictures``,
``--no-progress``, ``--checkpoint PATH`` (write one at the end), ``--resume PATH`` (continue
from one), ``--show`` (an interactive window when there is a display), ``--tiny`` (the
example's seconds-long smoke configuration). ``warpmpm run EXAMPLE --help`` lists the
example's own options too. ``--set KEY=VALUE`` (repeatable) sets one of the example's own
options or a field of its solver configuration (``--set cfl=0.3 --set gravity=0/0/-9.81``);
an unknown key is refused with the valid ones. A scene file (see
:func:`warpmpm.gallery.load_scene_file`) runs like a built-in example, into ``OUT/NAME/`` for
``NAME.py``. ``warpmpm --version`` prints the versions of warpmpm, Warp and
Python; ``--verbose`` (or ``WARPMPM_VERBOSE=1``) shows Warp's own start-up output, which is
hidden otherwise. The progress bar shows steps per second and the current
relative energy error (Eq. 17 summed, over the initial energy).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import warnings

__all__ = ["main", "build_parser", "parse_run", "apply_settings", "is_scene_file", "valid_devices"]


def valid_devices() -> list[str]:
    """Warp device names on this machine (``cpu``, ``cuda``, ``cuda:0``, ...)."""
    import warp as wp

    wp.init()
    names = [d.alias for d in wp.get_devices()]
    if any(n.startswith("cuda:") for n in names):
        names.insert(1, "cuda")
    return names


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its errors one ``warpmpm: error: ...`` line (exit status 2) like
    every other error of the command line, instead of a usage block."""

    #: the help to point to (``run`` of a named example: that example's, which lists its options)
    help_command: str | None = None

    def error(self, message):
        sub = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        self.exit(2, f"warpmpm: error: {sub}{message} (see '{self.help_command or self.prog + ' --help'}')\n")


def _quiet_warp(verbose: bool = False):
    from .warp_setup import quiet_warp

    quiet_warp(verbose or None)  # None: WARPMPM_VERBOSE decides


def _common(ap: argparse.ArgumentParser):
    g = ap.add_argument_group("run options")
    g.add_argument("--device", default=None, help="Warp device (default: cuda:0 when present, else cpu)")
    g.add_argument("--precision", default="float64", help="float32 or float64 (default float64)")
    g.add_argument("--scheme", default=None, help="USF, USL, MUSL, USAVG or any registered scheme (default: the example's)")
    n = g.add_mutually_exclusive_group()
    n.add_argument("--steps", type=int, default=None, help="time steps to run")
    n.add_argument("--periods", type=float, default=None, help="characteristic periods to run (default: the example's)")
    g.add_argument("--out", default="warpmpm-out", help="output folder; results go to OUT/EXAMPLE/ (default warpmpm-out)")
    g.add_argument("--frames", type=int, default=40,
                   help="frames recorded over the run: one every ceil(steps/N) steps after the first, so at most N, "
                        "and the last step's (default 40)")
    g.add_argument("--field", default=None, help="field shown in the pictures (default: the example's); "
                                                 "see `warpmpm fields`")
    g.add_argument("--component", default=None, choices=["x", "y", "z"], help="component of a vector field")
    g.add_argument("--deform-scale", type=float, default=None, help="magnify displacements in the pictures")
    g.add_argument("--fps", type=float, default=12.0, help="animation frames per second (default 12)")
    g.add_argument("--no-vtk", action="store_true", help="do not write the ParaView .vtp/.pvd files")
    g.add_argument("--no-animation", action="store_true", help="do not write the GIF/MP4 animation")
    g.add_argument("--no-pictures", action="store_true", help="no PyVista pictures at all (still nor animation)")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    g.add_argument("--checkpoint", default=None, metavar="PATH", help="write a checkpoint (.npz) at the end")
    g.add_argument("--resume", default=None, metavar="PATH", help="continue from a checkpoint of the same example "
                                                                  "and options")
    g.add_argument("--show", action="store_true", help="open the still in a window (needs a display)")
    g.add_argument("--tiny", action="store_true", help="the example's seconds-long smoke configuration")
    g.add_argument("--verbose", action="store_true", help="show Warp's own start-up and module-load output")
    g.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE",
                   help="set one of the example's own options or a field of its solver configuration "
                        "(cfl, dt, gravity, shape_function, transfer, check_interval...); VALUE is a number, "
                        "true/false, none, numbers separated by '/' (gravity=0/0/-9.81) or text; repeatable")


def build_parser(example=None, name: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; with an :class:`~warpmpm.gallery.Example`, ``run`` knows its options
    (``name``: the example as typed, for the help its errors point to)."""
    from .gallery import DEFAULT_EXAMPLE, EXAMPLES

    ap = _Parser(prog="warpmpm", description="Explicit 3D MPM on NVIDIA Warp: run the examples.",
                                 epilog=f"with no command: warpmpm run {DEFAULT_EXAMPLE}")
    ap.add_argument("-V", "--version", action="version", version=version_text())
    sub = ap.add_subparsers(dest="command")
    sub.add_parser("list", help="list the examples")
    sub.add_parser("fields", help="list the output fields")
    run = sub.add_parser("run", help="run an example or a scene file",
                         description=example.summary if example else _SCENE_FILE_HELP)
    run.add_argument("example", help="example name (" + ", ".join(EXAMPLES) + ") or a scene file path/to/scene.py")
    _common(run)
    if name is not None:  # (the top level reports unknown options of the run)
        run.help_command = ap.help_command = f"warpmpm run {name} --help"
    if example is not None and example.arguments is not None:
        example.arguments(run.add_argument_group(f"{example.name} options"))
    return ap


_SCENE_FILE_HELP = ("EXAMPLE is a built-in example or a scene file: a Python file (NAME.py) that defines "
                    "setup(args) returning a warpmpm.gallery.Setup, and optionally arguments(parser) for its own "
                    "options, SUMMARY, SCHEME and TINY; it runs like the built-in examples, into OUT/NAME/.")


def is_scene_file(name: str) -> bool:
    """Whether ``warpmpm run NAME`` names a scene file rather than a built-in example."""
    import os

    return name.endswith(".py") or os.sep in name or "/" in name


def _typed(text: str):
    """A ``--set`` value: true/false, none, an int, a float, numbers separated by '/' (a
    tuple), or the text itself."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "none":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if "/" in text:
        items = [_typed(t) for t in text.split("/")]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            return tuple(items)
    return text


def _example_option(action, key: str, text: str):
    """``text`` as the value of the example's option ``action`` (its type, choices)."""
    value = _typed(text)
    option = action.option_strings[0] if action.option_strings else key
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ValueError(f"--set {key}={text}: {option} is true or false")
    elif action.type in (int, float) or (action.type is None and isinstance(action.default, (int, float))
                                         and not isinstance(action.default, bool)):
        kind = action.type or type(action.default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
            raise ValueError(f"--set {key}={text}: {option} is {'an integer' if kind is int else 'a number'}")
        value = kind(value)
    elif action.type is not None:
        try:
            value = action.type(text)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--set {key}={text}: {exc}") from None
    else:
        value = text  # a text option keeps its text as given (--set material=Name:k=v)
    if action.choices is not None and value not in action.choices:
        raise ValueError(f"--set {key}={text}: {option} is one of {', '.join(map(str, action.choices))}")
    return value


def apply_settings(example, args) -> dict:
    """Apply ``args.settings`` (the ``--set KEY=VALUE`` texts) to ``args``: a key naming one of
    the example's own options sets it, typed like the option; a key naming a solver
    configuration field (see :func:`warpmpm.gallery.config_settings`; ``physics.cfl`` works
    too) is returned in {field: value}, for the run to apply. Raises ``ValueError`` for a text
    without '=', an unknown key (naming the valid ones) or a value of the wrong type."""
    from .gallery import config_settings

    own = {}
    if example.arguments is not None:
        probe = argparse.ArgumentParser(add_help=False)
        example.arguments(probe)
        own = {a.dest: a for a in probe._actions}
    fields = config_settings()
    config = {}
    for item in args.settings:
        key, eq, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not eq or not key:
            raise ValueError(f"--set {item!r}: write KEY=VALUE")
        part, dot, name = key.partition(".")
        if dot and part in ("physics", "run", "perf") and fields.get(name) == part:
            key = name
        if key in own:
            setattr(args, key, _example_option(own[key], key, text))
        elif key in fields:
            config[key] = _typed(text)
        else:
            hint = " (use --scheme, --precision, --device)" if key in ("scheme", "precision", "device") else ""
            mine = f"{example.name}'s options: {', '.join(own)}; " if own else ""
            raise ValueError(f"--set {key}: unknown key{hint}; valid keys: {mine}the solver configuration's "
                             f"{', '.join(fields)}")
    return config


def _fail(msg: str) -> int:
    print(f"warpmpm: error: {msg}", file=sys.stderr)
    return 2


def _tiny_options(tiny, given, known=()):
    """The example's tiny options less those the user gives (``--steps`` replaces ``--periods``),
    the user's abbreviations of ``known`` option names read as argparse reads them."""
    def full(opt):
        hits = [k for k in known if k.startswith(opt)]
        return opt if opt in known or len(hits) != 1 else hits[0]

    drop = {full(a.split("=", 1)[0]) for a in given if a.startswith("--")}
    if "--steps" in drop or "--periods" in drop:  # one of the two replaces the other
        drop |= {"--steps", "--periods"}
    out, i = [], 0
    while i < len(tiny):
        opt = tiny[i]
        takes_value = i + 1 < len(tiny) and not tiny[i + 1].startswith("--")
        if opt not in drop:
            out += tiny[i:i + 1 + takes_value]
        i += 1 + takes_value
    return out


def _run_option_strings(parser) -> list[str]:
    """The long option names of ``parser``'s ``run`` command."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and "run" in action.choices:
            return [o for a in action.choices["run"]._actions for o in a.option_strings if o.startswith("--")]
    return []


def parse_run(argv):
    """Parse ``EXAMPLE [options]`` of ``warpmpm run``: returns (example, args) with the
    scheme, precision, device and field checked. Raises ``ValueError`` naming the valid
    choices for an unknown example, scheme, precision, device or field."""
    from .gallery import EXAMPLES, load_scene_file

    name = argv[0]
    if is_scene_file(name):
        example = load_scene_file(name)
    elif name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}: choose one of {', '.join(EXAMPLES)} (see 'warpmpm list') "
                         f"or give a scene file path/to/scene.py")
    else:
        example = EXAMPLES[name]
    rest = argv[1:]
    parser = build_parser(example, name)
    if "--tiny" in rest:
        rest = [*_tiny_options(example.tiny, rest, _run_option_strings(parser)), *rest]
    args = parser.parse_args(["run", name, *rest])
    args.config_settings = apply_settings(example, args)

    _quiet_warp(args.verbose)
    from .fields import FIELDS
    from .precision import get_precision
    from .scheduler import SCHEMES
    from .model import default_device

    args.scheme = example.scheme if args.scheme is None else args.scheme
    schemes = {k.upper(): k for k in SCHEMES}
    if args.scheme.upper() not in schemes:
        raise ValueError(f"unknown scheme {args.scheme!r}: choose one of {', '.join(SCHEMES)}")
    args.scheme = schemes[args.scheme.upper()]
    try:
        get_precision(args.precision)
    except ValueError:
        raise ValueError(f"unknown precision {args.precision!r}: choose one of float32, float64") from None
    devices = valid_devices()
    if args.device is None:
        args.device = default_device()
    elif args.device not in devices:
        if args.device.startswith("cuda") and not any(d.startswith("cuda") for d in devices):
            raise ValueError(f"device {args.device!r}: no CUDA device is present on this machine; "
                             f"choose one of {', '.join(devices)}")
        raise ValueError(f"unknown device {args.device!r}: choose one of {', '.join(devices)}")
    if args.field is not None and args.field not in FIELDS and not args.field.startswith("internal:"):
        raise ValueError(f"unknown field {args.field!r}: choose one of {', '.join(FIELDS)} or internal:NAME")
    if args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.periods is not None and not (math.isfinite(args.periods) and args.periods > 0):
        raise ValueError(f"--periods must be a finite number > 0, got {args.periods}")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps must be a finite number > 0 (animation frames per second), got {args.fps}")
    if args.deform_scale is not None and not (math.isfinite(args.deform_scale) and args.deform_scale > 0):
        raise ValueError(f"--deform-scale must be a finite number > 0, got {args.deform_scale}")
    for option in ("out", "checkpoint", "resume"):
        value = getattr(args, option)
        if value is not None and not value.strip():
            raise ValueError(f"--{option} must be a path, got an empty one")
    return example, args


def version_text() -> str:
    """``warpmpm X.Y.Z (Warp A.B.C, Python D.E.F)``: what ``--version`` prints."""
    import platform

    import warp

    from . import __version__

    return f"warpmpm {__version__} (Warp {warp.config.version}, Python {platform.python_version()})"


def main(argv=None) -> int:
    """Entry point of ``warpmpm`` and ``python -m warpmpm``; returns the exit status."""
    from .gallery import DEFAULT_EXAMPLE, EXAMPLES

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["--version"], ["-V"]):
        print(version_text())
        return 0
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["run", DEFAULT_EXAMPLE, *argv]  # options alone apply to the default example
    if argv[0] in ("list", "fields") and len(argv) > 1 and argv[1] not in ("-h", "--help"):
        return _fail(f"'{argv[0]}' takes no arguments, got {' '.join(argv[1:])!r}")
    if argv[0] in ("list", "fields"):
        if argv[0] == "list":
            width = max(map(len, EXAMPLES))
            for name, ex in EXAMPLES.items():
                print(f"{name:{width}s}  {ex.summary}" + ("   (default)" if name == DEFAULT_EXAMPLE else ""))
        else:
            from .fields import FIELDS

            width = max(map(len, FIELDS))
            for name, f in FIELDS.items():
                print(f"{name:{width}s}  {f.description} [{f.quantity}]")
            print(f"{'internal:NAME':{width}s}  a material's internal variable NAME (by its internal_names)")
        return 0
    if argv[0] != "run":
        if argv[0] in ("-h", "--help"):
            build_parser().print_help()
            return 0
        return _fail(f"unknown command {argv[0]!r}: use 'run EXAMPLE', 'list' or 'fields'")
    if len(argv) < 2 or argv[1].startswith("-"):
        if len(argv) >= 2 and argv[1] in ("-h", "--help"):
            build_parser().parse_args(["run", "-h"])
        return _fail(f"'run' needs an example name (one of {', '.join(EXAMPLES)}) or a scene file path/to/scene.py")
    try:
        example, args = parse_run(argv[1:])
    except ValueError as exc:
        return _fail(str(exc))
    except SystemExit as exc:  # argparse has printed its one line (or the help): its status
        return exc.code if isinstance(exc.code, int) else 2

    from .gallery import run_example
    from .simulation import SimulationError, terminate_at_step_boundary

    # a batch system's time limit, `kill` and `timeout` send SIGTERM: it stops the run as Ctrl-C
    # does (at a step boundary, the checkpoint asked for and the frames so far written), also in
    # a script's background job, where SIGINT is ignored
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, terminate_at_step_boundary)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            run_example(example, args)
    except KeyboardInterrupt as exc:
        # Ctrl-C: one line saying where the run stopped (and where its checkpoint is), the
        # shell's status for an interrupt
        print(f"warpmpm: {exc.args[0] if exc.args else 'interrupted'}", file=sys.stderr)
        return 130
    except (ValueError, OSError, SimulationError) as exc:
        # OSError covers a missing --resume file and a disk that fills up or turns read-only
        text = (str(exc) if not isinstance(exc, OSError) or not exc.strerror
                else f"{exc.strerror}: {exc.filename!r}" if exc.filename else exc.strerror)
        if "RunConfig(" in text:  # the API's advice, in the command line's terms
            text += " (on the command line RunConfig's fields are --set NAME=VALUE, e.g. --set out_of_grid=remove)"
        return _fail(text)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """The solver's own warnings as one line of the command's (the source line that raised one
    says nothing to a command-line user); others as Python shows them."""
    from .simulation import AccuracyWarning, PerformanceWarning, StabilityWarning

    out = sys.stderr if file is None else file
    if issubclass(category, (AccuracyWarning, PerformanceWarning, StabilityWarning)):
        print(f"warpmpm: warning ({category.__name__}): {message}", file=out)
    else:
        print(warnings.formatwarning(message, category, filename, lineno, line), end="", file=out)
