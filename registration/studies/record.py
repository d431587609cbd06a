"""Rerun recordings of a study: every registration of our methods in one ``.rrd``.

Studies run in worker processes, which cannot share one recording; ``record_study`` therefore
replays the study's runs of *our* methods in this process with a ``RerunInspector`` (baselines
have no loop to inspect). Pairs studies get a timeline per run (``dataset|pair|level|sample|method``),
sequence studies a timeline per frame (``method/frameNNNNN``); the inspector's ``pair`` timeline
and ``study/*`` scalars compare them.
"""

from __future__ import annotations

from pathlib import Path

from ..icp.loop import ICP
from ..types import RegistrationError


def record_study(study_yaml, rrd_path: str | Path | None, limit: int | None = None, spawn: bool = False,
                 separate_pairs: str = "entities") -> int:
    """Record a study's registrations (our methods) into one Rerun recording.

    Parameters
    ----------
    study_yaml : path
        The study file.
    rrd_path : path or None
        The ``.rrd`` to write (None with ``spawn=True``: only the live viewer).
    limit : int, optional
        As for ``run_study`` (recording every run of a full study is large: use a limit).
    spawn : bool
        Also open the Rerun viewer.
    separate_pairs : {"entities", "timelines"}
        How runs are kept apart in the recording (see ``RerunInspector``).

    Returns
    -------
    int
        Registrations recorded.
    """
    from ..viz.rerun_inspector import RerunInspector
    from .datasets import load_pair
    from .pairs import expand_runs, initial_guess, method_for, our_config
    from .schema import load_study

    study = load_study(study_yaml)
    n = 0
    with RerunInspector(recording_path=rrd_path, spawn=spawn, application_id=f"registration study {study.name}",
                        separate_pairs=separate_pairs) as insp:
        if study.kind == "sequence":
            from .sequences import ensure_sequence_data, load_sequence, scan_to_scan

            for ds0 in study.datasets:
                ds = ensure_sequence_data(ds0)
                seq = load_sequence(ds, limit)
                init_mode = ds.get("init") or ("odometry" if seq.odometry is not None else "constant_velocity")
                for m in study.methods:
                    rm = method_for(m, ds["name"])
                    if rm is None or "baseline" in rm:
                        continue
                    scan_to_scan(seq, rm, init_mode, study.threads, inspector=insp)
                    n += len(seq.frames) - 1
            return n
        for spec in expand_runs(study, limit):
            m = spec["method"]
            if "baseline" in m:
                continue
            pair = load_pair(spec["dataset"], spec["pair"])
            _, init = initial_guess(spec, pair)
            insp.start_pair(spec["run_id"])
            try:
                ICP(our_config(m, study.threads), inspector=insp).register(pair.source, pair.target, init=init)
            except RegistrationError:
                continue  # recorded as a failed run by run_study; nothing to draw
            n += 1
    return n
