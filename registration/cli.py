"""Command line: ``registration align | evaluate | variants | demo``.

Exit codes (all commands): 0 converged and every quality gate passed; 1 internal error; 2 bad usage
or unreadable input; 3 did not converge; 4 converged but a quality gate or a verification signal failed
(the pose is not to be trusted); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from . import resources
from .backends import BACKENDS
from .solvers import VARIANTS

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_NOT_CONVERGED, EXIT_QUALITY = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report a Ctrl-C

EXIT_HELP = (
    "Exit codes: 0 converged and every quality gate passed; 1 internal error; 2 bad usage or "
    "unreadable input; 3 did not converge; 4 converged but a quality gate or a verification signal "
    "failed (unverified: do not trust the pose); 130 interrupted."
)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Rigid scan registration (ICP and its variants) for 2D laser scans and 3D clouds. " + EXIT_HELP,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: options with their metavars, no "<bool>" type column
)



def _version(value: bool) -> None:
    if value:
        from . import __version__
        from .compiled import status

        typer.echo(f"registration {__version__} ({status()})")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _main_options(
    version: Annotated[bool, typer.Option("--version", metavar="", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Rigid scan registration (ICP and its variants) for 2D laser scans and 3D clouds."""
    import warnings

    # numpy's floating-point RuntimeWarnings (overflow, 0/0 on a degenerate input) would print
    # before the one-line error or result: the cases we know are checked and reported by name.
    # REGISTRATION_SHOW_WARNINGS=1 keeps them (the hostile-input tests do, to catch new ones).
    if os.environ.get("REGISTRATION_SHOW_WARNINGS", "") in ("", "0"):
        warnings.filterwarnings("ignore", category=RuntimeWarning)


def _global_names() -> tuple[str, ...]:
    from .globalreg.base import GLOBAL_METHODS

    return GLOBAL_METHODS.names()


def _fail(msg: str, code: int = EXIT_USAGE) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def _angle(tok: str) -> float:
    """An angle in degrees, or radians with a ``rad`` suffix (``90``, ``90deg``, ``1.5708rad``)."""
    t = tok.strip().lower()
    if t.endswith("rad"):
        return float(t[:-3])
    return float(np.radians(float(t[:-3] if t.endswith("deg") else t)))


def _parse_init(spec: str | None, dim: int) -> np.ndarray | None:
    """``--init``: a matrix file, or ``x,y,yaw`` / ``x,y,z,roll,pitch,yaw`` in metres and degrees.

    Angles are degrees, as every printed pose is (a ``rad`` suffix gives radians), so a pose copied
    from a summary line back into ``--init`` means the same pose.
    """
    from . import lie

    if spec is None:
        return None
    p = Path(spec)
    if os.path.exists(spec):  # (os.path: a name too long for the OS is "not a file", not an exception)
        from .io.limits import check_regular_file
        from .types import RegistrationError

        try:
            check_regular_file(p, spec)
            text = p.read_text(errors="replace") if p.stat().st_size <= 1_000_000 else ""
        except (RegistrationError, OSError) as exc:
            _fail(f"--init {exc}")
        if not text.strip():
            _fail(f"--init {spec}: empty or too large for a {dim + 1}x{dim + 1} matrix file")
        try:
            with np.errstate(all="ignore"):
                T = np.loadtxt(io.StringIO(text), ndmin=2)
        except ValueError as exc:
            _fail(f"--init {spec}: not a numeric matrix ({' '.join(str(exc).split())})")
    else:
        try:
            parts = spec.split(",")
            n_lin = 2 if dim == 2 else 3
            v = [float(x) for x in parts[:n_lin]] + [_angle(x) for x in parts[n_lin:]]
        except ValueError:
            _fail(f"--init {spec!r}: neither a matrix file nor x,y,yaw / x,y,z,roll,pitch,yaw (m, deg)")
        if not np.all(np.isfinite(v)):
            _fail(f"--init {spec!r}: values must be finite")
        if dim == 2 and len(v) == 3:
            T = lie.from_xytheta(*v)
        elif dim == 3 and len(v) == 6:
            from scipy.spatial.transform import Rotation

            T = np.eye(4)
            T[:3, :3] = Rotation.from_euler("xyz", v[3:]).as_matrix()
            T[:3, 3] = v[:3]
        else:
            _fail(f"--init {spec!r}: expected {'x,y,yaw' if dim == 2 else 'x,y,z,roll,pitch,yaw'} (m, deg)")
    if T.shape != (dim + 1, dim + 1) or not np.all(np.isfinite(T)) or not lie.is_rigid(T):
        _fail(f"--init {spec}: not a rigid {dim + 1}x{dim + 1} transform")
    return T


def _pose_numbers(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(translation (m), angles (deg))`` of a pose: ``yaw`` in 2D, ``roll, pitch, yaw`` (xyz Euler) in 3D."""
    if T.shape == (3, 3):
        return T[:2, 2], np.degrees([np.arctan2(T[1, 0], T[0, 0])])
    from scipy.spatial.transform import Rotation

    return T[:3, 3], np.degrees(Rotation.from_matrix(T[:3, :3]).as_euler("xyz"))


def pose_text(T: np.ndarray) -> str:
    """A pose as the summary prints it (m, deg); ``--init`` reads the same numbers back."""
    t, a = _pose_numbers(T)
    if T.shape == (3, 3):
        return f"x={t[0]:.4f} m  y={t[1]:.4f} m  yaw={a[0]:.4f} deg"
    return f"x={t[0]:.4f} y={t[1]:.4f} z={t[2]:.4f} m  roll={a[0]:.3f} pitch={a[1]:.3f} yaw={a[2]:.3f} deg"


def init_arg(T: np.ndarray) -> str:
    """The ``--init`` argument for a pose (m, deg)."""
    return ",".join(f"{v:.6g}" for v in np.concatenate(_pose_numbers(T)))


def _flag_overrides(max_distance=None, backend=None, voxel=None, verify=None) -> dict:
    """Command-line flags as config overrides (they win over the YAML file)."""
    out: dict = {}
    if verify is not None:
        out["verify"] = {"mode": verify}
    if max_distance is not None:
        out["max_correspondence_distance"] = max_distance
    if backend is not None:
        out["backend"] = backend
    if voxel is not None:
        try:
            sizes = [float(v) for v in voxel.split(",")]
        except ValueError:
            _fail(f"--voxel {voxel!r}: a number or a comma-separated list of numbers")
        out["voxel_size"] = sizes[0] if len(sizes) == 1 else sizes
    return out


def _exit_code(result) -> int:
    if not result.converged:
        return EXIT_NOT_CONVERGED
    if not result.quality.passed:
        return EXIT_QUALITY
    return EXIT_OK


def _summary(result) -> str:
    T = result.T_target_source
    pose = pose_text(T)
    lines = [
        f"pose T_target_source: {pose}",
        "matrix:\n" + np.array2string(T, precision=6, suppress_small=True),
        f"variant: {result.variant}   converged: {result.converged} ({result.stop_reason})   "
        f"iterations: {result.iterations}",
        f"inliers: {result.n_inliers}/{result.n_source}   fitness: {result.fitness:.3f}   "
        f"inlier RMSE: {result.inlier_rmse:.4g} m",
        f"Hessian eigenvalues: {np.array2string(result.eigenvalues, precision=4)}   "
        f"condition (scaled): {result.condition_number:.3g}",
    ]
    if result.is_degenerate:
        lines.append("degenerate directions (twist x,y,[z],rot): "
                     + "; ".join(np.array2string(v, precision=3) for v in result.degenerate_directions))
    if result.verification:
        lines.append("verification: " + "   ".join(_check_line(c) for c in result.verification))
    g = result.global_alignment
    if g is not None:
        lines.append(_global_line(g))
    verdict = "PASS" if result.quality.passed else "FAIL: " + "; ".join(result.quality.reasons)
    lines.append(f"quality: {verdict}")
    return "\n".join(lines)


def _global_line(g) -> str:
    """``global alignment: tls over the whole space, 312 ms, 3 hypotheses, 1 refined (evidence ...)``."""
    refined = [c for c in g.candidates if c.T_refined is not None]
    fits = ", ".join(f"{c.evidence:.2f}{'' if c.verified else '?'}" for c in refined)
    margin = "" if not np.isfinite(g.margin) else f"; runner-up at {100 * g.margin:.0f} % of the best"
    chosen = "none found" if g.chosen < 0 else f"hypothesis {g.chosen + 1} taken"
    return (f"global alignment: {g.method} over {g.window}, {1000 * g.time_s:.0f} ms, {len(g.candidates)} "
            f"hypotheses, {len(refined)} refined (evidence {fits or '-'}; ? = unverified); {chosen}{margin}"
            + ("; AMBIGUOUS" if g.ambiguous else ""))


def _check_line(c) -> str:
    """``name value (ok | FAIL | skipped: why)`` for the summary."""
    if c.passed is None:
        return f"{c.name} skipped ({c.detail.split(': ', 1)[-1]})"
    return f"{c.name} {c.value:.3g} ({'ok' if c.passed else 'FAIL'})"


def _choice(flag: str, names):
    """A typer ``parser`` that accepts one of ``names`` (a usage error listing them otherwise)."""
    allowed = tuple(names)

    def parse(value: str) -> str:
        if value not in allowed:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(allowed)}")
        return value

    return parse


MAX_POINTS_HELP = ("Refuse input files of more points than this (and files larger than it implies, stored or "
                   "decompressed); default $REGISTRATION_MAX_POINTS or 30,000,000.")


@app.command()
def align(
    source: Annotated[str, typer.Argument(metavar="SOURCE", help="Source file (moved onto the target); "
                                          "log.clf.bz2#N for a scan.")],
    target: Annotated[str, typer.Argument(metavar="TARGET", help="Target file.")],
    variant: Annotated[str | None, typer.Option(metavar="NAME",
                                                parser=_choice("--variant", (*VARIANTS.names(), "auto")),
                                                help=" | ".join((*VARIANTS.names(), "auto")))] = None,
    config: Annotated[str | None, typer.Option(metavar="PRESET", help="YAML preset: a path, or a bundled name ("
                                                    + ", ".join(resources.presets()) + ").")] = None,
    init: Annotated[str | None, typer.Option(metavar="GUESS", help="Initial T_target_source: a matrix file, "
                                             "x,y,yaw or x,y,z,roll,pitch,yaw in m and DEGREES (as the summary "
                                             "prints poses; suffix an angle with 'rad' for radians), or 'global' "
                                             "(no guess: global alignment, then ICP and verification). Default: "
                                             "the log's odometry for two scans of one CARMEN log, else the "
                                             "identity.")] = None,
    search: Annotated[str | None, typer.Option(metavar="M,DEG", help="Search a window about --init instead of "
                                               "trusting it: max translation (m), max rotation (deg), e.g. 3,180.")
                      ] = None,
    global_method: Annotated[str | None, typer.Option(metavar="NAME",
                                                      parser=_choice("--global-method", ("auto", *_global_names())),
                                                      help="Global method for --init global / --search: auto | "
                                                           + " | ".join(_global_names()) + ".")] = None,
    backend: Annotated[str | None, typer.Option(metavar="NAME", parser=_choice("--backend", BACKENDS.names()),
                                                help=" | ".join(BACKENDS.names()))] = None,
    voxel: Annotated[str | None, typer.Option(metavar="M[,M...]", help="Voxel size (m), or a coarse-to-fine list: "
                                              "1.0,0.5,0.25")] = None,
    max_distance: Annotated[float | None, typer.Option(metavar="M", help="Correspondence distance gate (m).")] = None,
    max_points: Annotated[int | None, typer.Option(metavar="N", min=1, help=MAX_POINTS_HELP)] = None,
    output: Annotated[Path | None, typer.Option(metavar="FILE.json", help="Write every Result field + config as "
                                                "JSON.")] = None,
    save_aligned: Annotated[Path | None, typer.Option(metavar="FILE", help="Write the source's valid points, with "
                                                      "their attributes, transformed into the target frame (.npy, "
                                                      ".xyz/.txt/.csv, .pcd, .ply, .bin).")] = None,
    as_json: Annotated[bool, typer.Option("--json", metavar="", help="Machine-readable result on stdout, and "
                                          "nothing else there.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", metavar="", help="Print nothing but errors (with --json: "
                                        "the JSON only); use the exit code.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", metavar="", help="Also print, on stderr, what was "
                                          "parsed (the initial guess in m and deg and where it came from, the "
                                          "variant, backend and tolerances) and, after the run, both clouds' "
                                          "scene profiles and every length derived from them.")] = False,
    rerun: Annotated[Path | None, typer.Option(metavar="FILE.rrd", help="Save a Rerun recording (.rrd) of every "
                                               "iteration.")] = None,
    rerun_spawn: Annotated[bool, typer.Option("--rerun-spawn", metavar="", help="Open the Rerun viewer live "
                                              "(needs a display).")] = False,
    plot: Annotated[Path | None, typer.Option(metavar="FILE.png", help="Save a PNG: before/after overlay and "
                                              "convergence.")] = None,
    verify: Annotated[str | None, typer.Option(metavar="MODE", parser=_choice("--verify", ("off", "cheap", "thorough")),
                                               help="Verification: off | cheap (default: free space, residuals, "
                                                    "overlap) | thorough (+ swap and restarts).")] = None,
) -> None:
    """Register SOURCE onto TARGET and print the pose and its quality report."""
    from .io.limits import max_points_limit

    is_global = init is not None and init.strip().lower() == "global"
    window = _parse_search(search, is_global)
    outputs = {"--output": output, "--save-aligned": save_aligned, "--plot": plot, "--rerun": rerun}
    # before any work: a bad path fails at once, not after the run; no output may replace an input
    _check_outputs(outputs, (source, target, *(x for x in (config, init) if x and os.path.isfile(x))))
    if rerun_spawn:
        _check_display()
    with max_points_limit(max_points):
        src, tgt, T0, cfg, choice, warnings = _align_inputs(source, target, variant, config,
                                                             None if is_global else init, backend, voxel,
                                                             max_distance, verify, global_method)
    if save_aligned is not None:
        _check_cloud_output(save_aligned, src.dim)
    init_note = None
    if T0 is None and not is_global:
        T0, init_note = _odometry_init(source, target)
    if verbose and not quiet:
        _describe_inputs(cfg, T0, init, init_note, is_global, window)
    result = _register(src, tgt, "global" if is_global else T0, window, cfg, _inspector(rerun, rerun_spawn),
                       quiet, f"{source} onto {target}")
    notes = ([] if init_note is None else [f"note: {init_note}"]) + _core_note(cfg) + _plot(plot, result, src, tgt, T0)
    if save_aligned is not None:
        notes += _save_aligned(save_aligned, result, src)
    if not quiet:  # only once the run has gone through: an error stays a single line
        for w in (*warnings, *([] if as_json else notes)):
            typer.echo(w, err=True)
        if verbose and result.scene is not None:
            for line in result.scene.describe():
                typer.echo(line, err=True)
    payload = _payload(result, cfg, T0, choice)
    if init_note is not None:
        payload["init_source"] = init_note
    _report(result, payload, output, as_json, quiet)


def _check_outputs(outputs: dict[str, Path | None], inputs: tuple[str, ...]) -> None:
    """Exit 2 before the registration when an output cannot be written or would overwrite an input.

    Checks that each output is not a directory, that its folder exists (or can be made under an
    existing, writable folder) and is writable, that no two outputs are the same file, and that
    none is one of the input files (``--output`` equal to the source would replace the cloud with
    JSON).
    """
    seen: dict[str, str] = {}
    in_files = []
    for spec in inputs:
        path = spec if os.path.lexists(spec) else spec.rsplit("#", 1)[0]
        try:
            in_files.append(Path(path).resolve())
        except OSError:
            pass
    for flag, out in outputs.items():
        if out is not None:
            _check_output(flag, out, in_files, seen)


def _check_output(flag: str, out: Path, in_files: list[Path], seen: dict[str, str]) -> None:
    """One output of :func:`_check_outputs`."""
    try:
        res = out.resolve()
    except OSError as exc:
        _fail(f"{flag} {out}: {exc.strerror or exc}")
    _check_name_length(flag, out, res)
    if os.path.isdir(res):
        _fail(f"{flag} {out}: is a directory; give a file name")
    if os.path.exists(res) and not os.path.isfile(res):  # a device or FIFO: renaming over it replaces the node
        _fail(f"{flag} {out}: exists and is not a regular file; give a file name")
    if res in in_files:
        _fail(f"{flag} {out}: is an input file; refusing to overwrite it")
    if str(res) in seen:
        _fail(f"{flag} {out}: the same file as {seen[str(res)]}")
    seen[str(res)] = flag
    _check_writable_under(flag, out, res.parent)


def _check_writable_under(flag: str, given: Path, folder: Path) -> None:
    """Exit 2 unless ``folder``, or its nearest existing ancestor (made later), is a writable folder."""
    import tempfile

    parent = folder
    while not os.path.exists(parent):
        parent = parent.parent
    if not os.path.isdir(parent):
        _fail(f"{flag} {given}: {parent} is a file, not a folder")
    try:  # a real probe: os.access says yes to root on a read-only mount
        with tempfile.TemporaryFile(dir=parent, prefix=".registration-probe-"):
            pass
    except OSError as exc:
        _fail(f"{flag} {given}: cannot write in {parent} ({exc.strerror or exc})")


def _check_name_length(flag: str, given: Path, res: Path) -> None:
    """Exit 2 when a component of an output path is longer than the file system allows."""
    try:
        limit = os.pathconf(next((q for q in res.parents if os.path.isdir(q)), Path("/")), "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if any(len(part.encode()) > limit for part in res.parts):
        _fail(f"{flag} {str(given)[:60]}...: a file name longer than {limit} bytes")


def _check_folder(flag: str, folder: Path) -> None:
    """A report folder: a folder if it exists, else creatable under a writable folder; exit 2 otherwise."""
    res = folder.resolve()
    _check_name_length(flag, folder, res)
    if os.path.exists(res) and not os.path.isdir(res):
        _fail(f"{flag} {folder}: exists and is not a folder")
    _check_writable_under(flag, folder, res)


def _check_cloud_output(path: Path, dim: int) -> None:
    """``--save-aligned``: a format with a writer that takes a ``dim``-D cloud; exit 2 before running."""
    from .io.clouds import check_writable
    from .types import RegistrationError

    try:
        check_writable(path, dim)
    except RegistrationError as exc:
        _fail(f"--save-aligned {exc}")


def _check_display() -> None:
    """``--rerun-spawn`` opens a viewer window: without a display it would hang, so say so first."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        _fail("--rerun-spawn needs a display (DISPLAY / WAYLAND_DISPLAY are unset); save a recording with "
              "--rerun FILE.rrd and open it with `rerun FILE.rrd` where there is one")


def _odometry_init(source: str, target: str) -> tuple[np.ndarray | None, str | None]:
    """The log's odometry as the initial guess when both are scans of one CARMEN log, else (None, None)."""
    from .io.scans2d import log_odometry_guess

    guess = log_odometry_guess(source, target)
    return (None, None) if guess is None else guess


def _describe_inputs(cfg, T0, init, init_note, is_global, window) -> None:
    """``--verbose``: what was parsed, on stderr."""
    if is_global:
        where = "none: global alignment over the whole space"
    elif T0 is None:
        where = "identity (no --init)"
    else:
        where = f"{pose_text(T0)} (from {'--init ' + init if init else init_note}; as --init {init_arg(T0)})"
    typer.echo(f"initial guess: {where}", err=True)
    if window is not None:
        typer.echo(f"search window: +-{window[0]:g} m, +-{window[1]:g} deg about the guess", err=True)
    gate = cfg.max_correspondence_distance
    tol = cfg.translation_tolerance
    typer.echo(f"variant: {cfg.variant}   backend: {cfg.backend}   kernel: {cfg.kernel}   "
               f"voxel: {cfg.voxel_size}   max distance: {gate if isinstance(gate, str) else f'{gate} m'}   "
               f"tolerances: {'auto' if tol is None else f'{tol:g} m'}, {cfg.rotation_tolerance:g} rad "
               "(auto: from the scene, printed after the run)", err=True)


def _parse_search(spec: str | None, is_global: bool) -> tuple[float, float] | None:
    """``--search 3,180`` as (metres, degrees); exit 2 when malformed or combined with --init global."""
    if spec is None:
        return None
    from .globalreg.base import parse_search
    from .types import RegistrationError

    if is_global:
        _fail("--search needs a guess to centre on (--init x,y,yaw or a matrix); --init global searches everywhere")
    try:
        return parse_search(spec)
    except RegistrationError as exc:
        _fail(f"--search {spec!r}: {exc} (e.g. 3,180)")


def _align_inputs(source, target, variant, config, init, backend, voxel, max_distance, verify=None,
                  global_method=None):
    """Both clouds, the initial pose, the configuration (and the variant choice), warnings; exit 2 on bad input."""
    from .config import resolve_config
    from .io import load_cloud
    from .types import RegistrationError

    try:
        src = load_cloud(source)
        tgt = load_cloud(target)
        if src.dim != tgt.dim:
            _fail(f"{source} is {src.dim}D but {target} is {tgt.dim}D")
        warnings = []
        for name, c in ((source, src), (target, tgt)):
            n_bad = int((~np.isfinite(c.points).all(axis=1)).sum())
            if n_bad:
                warnings.append(f"warning: {name}: {n_bad} rows with NaN/inf are dropped")
        T0 = _parse_init(init, src.dim)
        overrides = _flag_overrides(max_distance=max_distance, backend=backend, voxel=voxel, verify=verify)
        if global_method is not None:
            overrides["global_alignment"] = {"method": global_method}
        choice = None
        if variant == "auto":
            from .choose import choose_variant

            choice = choose_variant(src, tgt)
            variant = choice.variant
            overrides = {**choice.overrides, **overrides}
        cfg = resolve_config(variant=variant, config=config, dim=src.dim, **overrides)
    except RegistrationError as exc:
        _fail(str(exc))
    return src, tgt, T0, cfg, choice, warnings


def _register(src, tgt, init, window, cfg, insp, quiet: bool, what: str):
    """``api.align`` with the inspector (closed afterwards) and, unless quiet, the progress line."""
    from .api import align
    from .types import RegistrationError
    from .viz.progress import ProgressLine

    progress = None if quiet else ProgressLine()
    try:
        return align(src, tgt, init=init, search=window, config=cfg, inspector=insp, progress=progress)
    except RegistrationError as exc:
        _fail(f"{what}: {exc}")
    finally:
        if progress is not None:
            progress.close()
        if insp is not None:
            insp.close()


def _plot(path: Path | None, result, src, tgt, T0) -> list[str]:
    """Draw ``--plot`` (when given) and return its notes (what it could not draw)."""
    if path is None:
        return []
    from .viz.plots import plot_notes, plot_result

    plot_result(result, src, tgt, path=path, init=T0)
    return [f"note: {n}" for n in plot_notes(result, src, tgt)]


def _core_note(cfg) -> list[str]:
    """A note when our loop runs in numpy because the compiled core is not built (no silent slow path)."""
    from .compiled import core, forced_pure, status

    if cfg.backend != "native" or core() is not None or forced_pure():
        return []
    return [f"note: {status()}; the numpy loop gives the same result, several times slower "
            "(reinstall with a C++ compiler and Eigen: README, 'Compiled core')"]


def _inspector(rerun: Path | None, spawn: bool):
    """A Rerun inspector when a recording or a live viewer is asked for, else None."""
    if rerun is None and not spawn:
        return None
    try:
        from .viz.rerun_inspector import RerunInspector
    except ImportError as exc:
        _fail(f"--rerun needs rerun-sdk ({exc})")
    return RerunInspector(recording_path=rerun, spawn=spawn, application_id="registration align")


def _save_aligned(path: Path, result, src) -> list[str]:
    """Write the source's valid points, with their attributes, in the target frame; the notes to print."""
    from .io import save_cloud
    from .io.aligned import aligned_cloud
    from .types import RegistrationError

    cloud, n_invalid = aligned_cloud(result.T_target_source, src)
    try:
        save_cloud(path, cloud)
    except RegistrationError as exc:
        _fail(str(exc))
    if n_invalid:
        return [f"note: {path}: {n_invalid} invalid points of the source (NaN/inf or (0, 0, 0)) not written"]
    return []


def _payload(result, cfg, T0, choice) -> dict:
    """Every Result field, the configuration, the initial pose, the variant choice and the versions."""
    from . import __version__
    from .compiled import status

    payload = result.to_dict()
    payload["config"] = cfg.model_dump()
    if T0 is not None:
        payload["init"] = T0.tolist()
    if choice is not None:
        payload["choice"] = choice.as_dict()
    payload["versions"] = {"registration": __version__, "numpy": np.__version__, "python": sys.version.split()[0],
                           "loop": status()}
    return payload


def _report(result, payload: dict, output: Path | None, as_json: bool, quiet: bool) -> None:
    """Write / print the result and leave with its exit code."""
    from .io import write_atomic

    if output is not None:
        try:
            write_atomic(output, json.dumps(payload, indent=1))
        except OSError as exc:  # checked before the run; the disk can still fill up meanwhile
            _fail(f"--output {output}: cannot write ({exc.strerror or exc})", EXIT_INTERNAL)
    if as_json:
        typer.echo(json.dumps(payload))
    elif not quiet:
        typer.echo(_summary(result))
    raise typer.Exit(_exit_code(result))


@app.command()
def choose(
    source: Annotated[str, typer.Argument(metavar="SOURCE", help="Source file.")],
    target: Annotated[str, typer.Argument(metavar="TARGET", help="Target file.")],
    as_json: Annotated[bool, typer.Option("--json", metavar="", help="Machine-readable output.")] = False,
) -> None:
    """Choose the variant for a pair from the target's local structure and print the evidence."""
    from .choose import choose_variant
    from .io import load_cloud
    from .types import RegistrationError

    try:
        src, tgt = load_cloud(source), load_cloud(target)
        if src.dim != tgt.dim:
            _fail(f"{source} is {src.dim}D but {target} is {tgt.dim}D")
        c = choose_variant(src, tgt)
    except RegistrationError as exc:
        _fail(str(exc))
    if as_json:
        typer.echo(json.dumps(c.as_dict()))
    else:
        typer.echo(f"variant: {c.variant} {c.overrides or ''}\nwhy: {c.reason}")


@app.command()
def evaluate(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="CARMEN log (.clf / .clf.bz2).")],
    relations: Annotated[Path, typer.Argument(metavar="RELATIONS",
                                              help="Relations file (t1 t2 dx dy dz droll dpitch dyaw).")],
    config: Annotated[str | None, typer.Option(metavar="PRESET", help="YAML preset.")] = None,
    variant: Annotated[str | None, typer.Option(metavar="NAME", parser=_choice("--variant", VARIANTS.names()),
                                                help="Variant: " + " | ".join(VARIANTS.names()))] = None,
    max_dt: Annotated[float, typer.Option(metavar="S", help="Only relations with t2 - t1 <= this (s).")] = 5.0,
    max_range: Annotated[float, typer.Option(metavar="M", min=0.0, help="No-return range (m).")] = 50.0,
) -> None:
    """Register the scan pairs of a relations file and report errors (Kümmerle et al. 2009)."""
    from .evaluation import evaluate_relations
    from .types import RegistrationError

    try:
        res = evaluate_relations(log, relations, config=config, variant=variant, max_dt=max_dt, max_range=max_range)
    except RegistrationError as exc:
        _fail(str(exc))
    typer.echo(json.dumps(res.summary(), indent=1))


@app.command()
def study(
    study_yaml: Annotated[Path, typer.Argument(metavar="STUDY",
                                               help="Study file (datasets x methods x perturbations), or a bundled "
                                               "study's name (" + ", ".join(resources.studies()) + ")")],
    output: Annotated[Path | None, typer.Option(metavar="DIR", help="Report folder (default: "
                                                "./study-results/<name>, under the current folder).")] = None,
    limit: Annotated[int | None, typer.Option(metavar="N", min=1,
                                              help="Reduced study: at most N pairs per dataset and N initial "
                                              "guesses per level (sequence studies: N frames).")] = None,
    workers: Annotated[int | None, typer.Option(metavar="N", min=1,
                                                help="Local worker processes (default: the CPU count; "
                                                "1: run in this process).")] = None,
    scheduler: Annotated[str | None, typer.Option(metavar="ADDRESS", help="Dask scheduler address (tcp://host:8786): "
                                                  "run the study on that cluster. Only connect to a scheduler you "
                                                  "trust: Dask sends results as pickles, which can run any code "
                                                  "here when unpickled.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", metavar="", help="No progress bar.")] = False,
    rerun: Annotated[Path | None, typer.Option(metavar="FILE.rrd",
                                               help="Also record our methods' registrations into one .rrd "
                                               "(replayed in this process; use --limit for big studies).")] = None,
    rerun_spawn: Annotated[bool, typer.Option("--rerun-spawn", metavar="", help="Open the Rerun viewer on it "
                                              "(needs a display).")] = False,
) -> None:
    """Run a comparison study (resumable: finished runs are kept) and write its tables, summary and plots."""
    from .studies import load_study, run_study
    from .types import RegistrationError

    if rerun_spawn:
        _check_display()
    if rerun is not None:
        _check_outputs({"--rerun": rerun}, ())
    try:
        from .studies import default_output

        out = output if output is not None else default_output(load_study(study_yaml).name)
        _check_folder("--output", out)
        df = run_study(study_yaml, out, limit=limit, workers=workers, scheduler=scheduler, progress=not quiet)
        if rerun is not None or rerun_spawn:
            from .studies.record import record_study

            n = record_study(study_yaml, rerun, limit=limit, spawn=rerun_spawn)
            if not quiet:
                typer.echo(f"recorded {n} registrations" + (f" to {rerun}" if rerun else ""))
    except RegistrationError as exc:
        _fail(str(exc))
    except (OSError, TimeoutError) as exc:  # e.g. no Dask scheduler at that address
        _fail(f"{scheduler or study_yaml}: {exc}")
    typer.echo(f"{len(df)} runs ({df.attrs.get('executed', 0)} executed, {df.attrs.get('reused', 0)} reused); "
               f"report: {out / 'summary.md'}")


@app.command()
def variants() -> None:
    """List every variant, kernel, backend and option with its meaning, default and range (from the registries)."""
    from .config.schema import GlobalOptions, ICPConfig, QualityGates, VerifyOptions
    from .globalreg.base import GLOBAL_METHODS
    from .quality.verify import SIGNALS
    from .weighting import KERNELS

    typer.echo("variants:")
    for v in VARIANTS.entries():
        dims = "/".join(f"{d}D" for d in v.dims)
        typer.echo(f"  {v.name} ({dims}): {v.description}\n      defaults: {dict(v.defaults)}; {v.reference}")
    typer.echo("kernels:")
    for k in KERNELS.entries():
        tuning = "" if k.tuning is None else f"; MAD tuning k = {k.tuning}"
        libs = f"; also on {', '.join(k.libraries)}" if k.libraries else ""
        typer.echo(f"  {k.name}: {k.description}{tuning}{libs}")
    typer.echo("backends:")
    for b in BACKENDS.entries():
        dims = "/".join(f"{d}D" for d in b.dims)
        typer.echo(f"  {b.name} ({dims}; {', '.join(b.variants)}): {b.description}")
    typer.echo("verification signals (verify.*):")
    for sig in SIGNALS.entries():
        typer.echo(f"  {sig.name}{' (thorough)' if sig.thorough else ''}: {sig.description}")
    typer.echo("global methods (global_alignment.method; --init global, --search):")
    for m in GLOBAL_METHODS.entries():
        why = m.missing()
        dims = "/".join(f"{d}D" for d in m.dims)
        typer.echo(f"  {m.name} ({dims}): {m.description}" + ("" if why is None else f" [unavailable: {why}]"))
    typer.echo("presets: " + ", ".join(resources.presets()))
    for title, model in (("options", ICPConfig), ("quality gates (quality.*)", QualityGates),
                         ("verification (verify.*)", VerifyOptions),
                         ("global alignment (global_alignment.*)", GlobalOptions)):
        typer.echo(f"\n{title}:")
        for name, f in model.model_fields.items():
            rng = [f"{type(m).__name__.lower()} {getattr(m, type(m).__name__.lower(), '')}"
                   for m in f.metadata if type(m).__name__ in ("Ge", "Gt", "Le", "Lt")]
            default = f.default if f.default_factory is None else "(see below)"
            extra = f"  [{', '.join(rng)}]" if rng else ""
            typer.echo(f"  {name} = {default!r}{extra}\n      {f.description or ''}")


@app.command("plot")
def plot_cmd(
    result_json: Annotated[Path, typer.Argument(metavar="RESULT.json",
                                                help="A result written by `registration align --output`.")],
    out: Annotated[Path, typer.Option("-o", "--output", metavar="FILE.png",
                                      help="PNG to write.")] = Path("registration.png"),
    source: Annotated[str | None, typer.Option(metavar="FILE",
                                               help="Source file, for the before/after overlay.")] = None,
    target: Annotated[str | None, typer.Option(metavar="FILE",
                                               help="Target file, for the before/after overlay.")] = None,
    width: Annotated[int, typer.Option(metavar="PX", min=100, max=20000, help="Width in pixels.")] = 1400,
    height: Annotated[int, typer.Option(metavar="PX", min=100, max=20000, help="Height in pixels.")] = 900,
) -> None:
    """Plot a saved result: convergence curve, and the before/after overlay when clouds are given."""
    from .io import load_cloud
    from .io.limits import check_regular_file
    from .types import RegistrationError
    from .viz.plots import plot_notes, plot_result

    _check_outputs({"--output": out}, (str(result_json), *(x for x in (source, target) if x)))
    try:
        st = check_regular_file(result_json, str(result_json))
        if st.st_size > 256 << 20:
            _fail(f"{result_json}: {st.st_size:,} bytes; not a result written by `registration align --output`")
        doc = json.loads(result_json.read_text(encoding="utf-8"))
    except RegistrationError as exc:
        _fail(str(exc))
    except (OSError, ValueError) as exc:
        _fail(f"{result_json}: not a readable result JSON ({' '.join(str(exc).split())})")
    if not isinstance(doc, dict) or "T_target_source" not in doc:
        _fail(f"{result_json}: not a result written by `registration align --output` (no T_target_source)")
    try:
        src = load_cloud(source) if source else None
        tgt = load_cloud(target) if target else None
        plot_result(doc, src, tgt, path=out, width=width, height=height)
        notes = plot_notes(doc, src, tgt)
    except (RegistrationError, ValueError, KeyError, TypeError) as exc:
        _fail(f"{result_json}: {' '.join(str(exc).split())}")
    for note in notes:
        typer.echo(f"note: {note}", err=True)


@app.command()
def demo(
    data: Annotated[Path | None, typer.Option(metavar="DIR",
                                              help="Folder with carmen-2d/aces.clf.bz2 and aces.relations "
                                              "(default: the data bundled with the package).")] = None,
) -> None:
    """Register the bundled ACES scan pairs (695 relations) and compare with odometry and plain ICP."""
    from rich.console import Console
    from rich.table import Table

    from . import resources
    from .evaluation import evaluate_relations

    if data is None:
        data = resources.data()
    log, rel = data / "carmen-2d" / "aces.clf.bz2", data / "carmen-2d" / "aces.relations"
    if not log.is_file() or not rel.is_file():
        _fail(f"{data}: bundled ACES data not found")
    console = Console(width=160)
    console.print("[bold]ACES building (Kümmerle et al. 2009): later scan onto earlier, odometry init, "
                  "relations with t2 - t1 <= 5 s[/bold]")
    runs = [
        ("point_to_line, recommended (scan2d_robust)", dict(config="scan2d_robust")),
        ("point_to_point, recommended", dict(variant="point_to_point")),
        ("point_to_line, no kernel", dict(variant="point_to_line", kernel="none")),
    ]
    table = Table()
    for col in ("method", "pairs", "trans mean ± std (m)", "median (m)", "max (m)", "rot mean ± std (°)",
                "median (°)", "converged", "verified", "median ms"):
        table.add_column(col, justify="right" if col != "method" else "left")
    odo = None
    for name, kw in runs:
        s = evaluate_relations(log, rel, **kw).summary()
        odo = s
        table.add_row(name, str(s["relations"]), f"{s['trans_mean_m']:.4f} ± {s['trans_std_m']:.4f}",
                      f"{s['trans_median_m']:.4f}", f"{s['trans_max_m']:.3f}",
                      f"{s['rot_mean_deg']:.3f} ± {s['rot_std_deg']:.3f}", f"{s['rot_median_deg']:.3f}",
                      f"{s['converged']}/{s['relations']}", f"{s['quality_passed']}/{s['relations']}",
                      f"{s['median_ms']:.2f}")
    table.add_row("odometry (the initial guess)", str(odo["relations"]), f"{odo['odom_trans_mean_m']:.4f}", "", "",
                  f"{odo['odom_rot_mean_deg']:.3f}", "", "", "", "")
    console.print(table)


def main() -> None:  # pragma: no cover - console entry for `python -m registration`
    from typer._click import exceptions as cx  # typer's own copy of click's exceptions

    try:
        code = app(standalone_mode=False)
    except cx.NoArgsIsHelpError as exc:
        typer.echo(exc.ctx.get_help() if exc.ctx is not None else "registration --help")
        sys.exit(EXIT_OK)
    except cx.UsageError as exc:  # click's boxed usage text would be many lines
        where = f" (registration {exc.ctx.info_name})" if exc.ctx is not None and exc.ctx.parent else ""
        msg = exc.format_message()
        typer.echo(f"error: {' '.join(msg.split())}{where}; see --help", err=True)
        sys.exit(EXIT_USAGE)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("error: interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except SystemExit:
        raise
    except MemoryError:
        typer.echo("error: out of memory (smaller inputs, a coarser --voxel or a lower --max-points help)", err=True)
        sys.exit(EXIT_INTERNAL)
    except Exception as exc:  # an internal error: one line, exit 1
        typer.echo(f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}", err=True)
        sys.exit(EXIT_INTERNAL)
    if code == EXIT_INTERRUPTED:  # typer turns Ctrl-C into Exit(130) before it reaches us
        typer.echo("error: interrupted", err=True)
    sys.exit(code if isinstance(code, int) else EXIT_OK)


if __name__ == "__main__":  # pragma: no cover
    main()
