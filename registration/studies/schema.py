"""The study file: pydantic models of its keys, and ``load_study``.

A study is a YAML file (``registration/resources/studies/*.yaml``)::

    name: pairs_3d
    kind: pairs                # or "sequence" (registration.studies.sequences)
    seed: 0                    # every initial guess derives from it (perturb.run_seed)
    samples: 10                # initial guesses per pair and level
    threads: 1                 # threads per run, for every library
    levels:                    # Pomerleau et al. 2013: fixed magnitudes, random directions
      easy:   {translation: 0.1, rotation_deg: 2}
      medium: {translation: 0.5, rotation_deg: 10}
      hard:   {translation: 1.0, rotation_deg: 20}
    success: {t_ok: 0.2, r_ok: 2.0}   # a run succeeds with t_err < t_ok (m) and r_err < r_ok (deg)
    datasets: [...]            # registration.studies.datasets (pairs), registration.studies.sequences
    methods:
      - {name: ours-p2plane, config: point_to_plane}                 # any preset + options
      - {name: ours-p2plane-o3d, config: point_to_plane, backend: open3d}
      - {name: kiss-icp, baseline: kiss_icp, options: {...}}         # registration.studies.baselines
      - name: ours-robust
        config: point_to_plane_robust
        by_dataset:            # per-dataset replacements (fnmatch patterns on the dataset name)
          "bun*": {config: partial_overlap_3d, options: {max_iterations: 100}}

A method may also name ``datasets: [patterns]`` to run on those only, or ``skip: true`` in a
``by_dataset`` entry. Top-level keys starting with ``x-`` are ignored (they hold YAML anchors).

Names (the study's, every dataset's and method's) become folder and file names: letters, digits
and ``-_.``, not starting with ``.``, no ``..``. A file whose YAML aliases expand to more than
``registration.config.load.MAX_YAML_NODES`` values (a "billion laughs") is refused before it is built.

Every mapping is checked against its model (``extra="forbid"``): an unknown key, a missing one, a
wrong type or an unknown ``kind`` fails with the key's path, in one line, as the configurations
do (``registration.config.load.validation_message``): ``datasets.1.voxel_size: Input should be a
valid number``, ``methods.0.foo: unknown key``. ``load_study`` then checks what needs more than
one mapping: unique names, and the configuration of each of our methods on each dataset.

The models only check. The rest of the code receives the datasets and methods as the plain
mappings of the file (plus ``_base``, the study's folder): run ids and spec hashes are computed from
them, so that results files written before these models existed still resume. The defaults written
here document those of the code that reads the mappings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from .. import resources
from ..config.load import read_yaml_mapping, validation_message
from ..types import RegistrationError
from .baselines import BASELINES
from .engine import StudyError
from .pairs import method_for, our_config
from .perturb import Level, parse_levels

__all__ = [
    "PAIR_DATASETS",
    "SEQUENCE_DATASETS",
    "BunnyConfDataset",
    "CarmenDataset",
    "FolderDataset",
    "Method",
    "MethodOverride",
    "PairFilesDataset",
    "PairsStudyFile",
    "PerturbationLevel",
    "RelationsDataset",
    "SequenceStudyFile",
    "SimulateSpec",
    "SimulatedObjectsDataset",
    "SimulatedPairDataset",
    "SimulatedRoomsDataset",
    "Study",
    "StudyError",
    "StudyFile",
    "SuccessThresholds",
    "load_study",
    "study_path",
    "validate_study_file",
]


def _error(loc: tuple, kind: str, message: str, ctx: dict, value) -> ValidationError:
    """A one-error ``ValidationError`` (raised in a validator, pydantic prefixes the outer path)."""
    return ValidationError.from_exception_data(
        "study", [{"type": PydanticCustomError(kind, message, ctx), "loc": loc, "input": value}]
    )


class _Strict(BaseModel):
    """Unknown keys are errors; missing required keys are named ``missing key``, like unknown ones."""

    model_config = ConfigDict(extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _required_keys(cls, data):
        if isinstance(data, dict):
            missing = [n for n, f in cls.model_fields.items() if f.is_required() and n not in data]
            if missing:
                raise ValidationError.from_exception_data("study", [
                    {"type": PydanticCustomError("missing_key", "missing key"), "loc": (n,), "input": data}
                    for n in missing
                ])
        return data


def _check_name(v: str) -> str:
    # a name becomes a folder or file name (output folder, trajectories, plots, the simulation cache):
    # one path component that cannot climb out (no "/", no ".."), and no "|" (run ids' separator)
    if not v or v.startswith(".") or ".." in v or not all((c.isascii() and c.isalnum()) or c in "-_." for c in v):
        raise PydanticCustomError(
            "bad_name", "a name is letters, digits and -_. (ASCII, not starting with '.', no '..'), not {name}",
            {"name": repr(v)})
    return v


Name = Annotated[str, AfterValidator(_check_name)]
"""A study, dataset or method name: it goes into run ids (parts separated by ``|``) and into paths."""


def _unique_names(items: list) -> list:
    names = [it.name for it in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PydanticCustomError("duplicate_name", "duplicate name(s) {names}", {"names": ", ".join(dup)})
    return items


def _by_kind(models: dict[str, type[BaseModel]], default: str | None, what: str):
    """A before-validator that validates a mapping with the model of its ``kind`` (error paths without a tag)."""

    def pick(value):
        if not isinstance(value, dict):
            raise PydanticCustomError("mapping_type", "a mapping of keys is expected, not {value}",
                                      {"value": type(value).__name__})
        kind = value.get("kind", default)
        if not isinstance(kind, str) or kind not in models:  # a list or mapping cannot be looked up
            raise _error(("kind",), "unknown_kind", "unknown kind {kind} for {what}",
                         {"kind": repr(kind), "what": what, "expected": ", ".join(models)}, kind)
        return models[kind].model_validate(value)

    return BeforeValidator(pick)


# ----------------------------------------------------------------------------- common parts
class PerturbationLevel(_Strict):
    """One perturbation level (Pomerleau et al. 2013): fixed magnitudes, random directions."""

    translation: float = Field(ge=0, description="Norm of every perturbation's translation (m).")
    rotation_deg: float = Field(ge=0, le=180, description="Rotation angle of every perturbation (degrees).")
    spread: Literal["fixed", "uniform"] = Field(
        "fixed", description="fixed magnitudes, or drawn uniformly up to them (translation over the disc/ball).")
    axis: Literal["any", "vertical"] = Field(
        "any", description="3D: a random rotation axis, or yaw only with a horizontal translation.")
    apply_to: Literal["guess", "source"] = Field(
        "guess", description="Perturb the initial guess, or move the source cloud (global methods ignore guesses).")
    samples: int | None = Field(None, ge=1, description="Samples at this level (default: the study's).")


class SuccessThresholds(_Strict):
    """A run succeeds with translation error < ``t_ok`` and rotation error < ``r_ok``."""

    t_ok: float = Field(0.1, gt=0, description="Translation threshold (m).")
    r_ok: float = Field(1.0, gt=0, description="Rotation threshold (degrees).")


class MethodOverride(_Strict):
    """A ``by_dataset`` entry: replaces the method's keys on the datasets its pattern matches."""

    variant: str | None = None
    config: str | dict[str, Any] | None = Field(None, description="A preset name or YAML file.")
    backend: str | None = None
    options: dict[str, Any] | None = Field(None, description="Merged into the method's options.")
    skip: bool | None = Field(None, description="Do not run the method on these datasets.")


class Method(_Strict):
    """A method: ours (a preset, variant, backend and options) or a peer library (``baseline``)."""

    name: Name
    variant: str | None = Field(None, description="Our variant (checked with the configuration).")
    config: str | dict[str, Any] | None = Field(None, description="A preset name or YAML file (ours).")
    backend: str | None = Field(None, description="Our loop's backend (default native).")
    baseline: str | None = Field(None, description="A peer library: one of registration.studies.baselines.")
    options: dict[str, Any] | None = Field(None, description="Configuration options (ours) or the baseline's.")
    init: Literal["guess", "global"] = Field(
        "guess", description="Ours: start from the run's guess, or a global alignment (registration.align "
                             "init='global').")
    search: list[float] | None = Field(
        None, min_length=2, max_length=2,
        description="Ours: search a window (max translation m, max rotation deg) about the guess.")
    by_dataset: dict[str, MethodOverride | None] | None = Field(
        None, description="Per-dataset replacements, keyed by fnmatch patterns on the dataset name.")
    datasets: list[str] | None = Field(None, description="Run on the datasets matching these patterns only.")
    description: str | None = None
    skip: bool | None = None

    @field_validator("baseline")
    @classmethod
    def _known_baseline(cls, v: str | None) -> str | None:
        if v is not None and v not in BASELINES:
            raise PydanticCustomError("unknown_baseline", "unknown baseline {name}",
                                      {"name": repr(v), "expected": ", ".join(BASELINES)})
        return v


class _Dataset(_Strict):
    name: Name
    description: str | None = None
    voxel_size: float | None = Field(None, ge=0, description="Voxel filter shared by every method (m).")
    max_range: float | None = Field(None, gt=0, description="Drop points farther than this (m).")
    levels: dict[str, PerturbationLevel] | None = Field(None, description="Replaces the study's levels.")
    success: SuccessThresholds | None = Field(None, description="Replaces the study's thresholds (per key).")
    diagnostics: dict[str, Any] | None = Field(
        None, description="Configuration of the shared diagnostics ({config|variant: ..., options...}).")


# ----------------------------------------------------------------------------- pair datasets
class _PairDataset(_Dataset):
    init: Literal["truth", "odometry", "identity"] = Field(
        "truth", description="The nominal pose the perturbations are applied to (odometry: relations only).")

    @model_validator(mode="after")
    def _odometry_needs_relations(self):
        if self.init == "odometry" and getattr(self, "kind", None) != "relations":
            raise _error(("init",), "init_odometry", "odometry is the nominal pose of relations datasets only",
                         {}, self.init)
        return self


class PairFilesDataset(_PairDataset):
    """Two cloud files and their ground truth."""

    kind: Literal["pair"] = "pair"
    source: str
    target: str
    truth: str | list[list[float]] = Field(description="A text file with T_target_source, or its rows.")


class BunnyConfDataset(_PairDataset):
    """Two Stanford scans and their ``bun.conf``."""

    kind: Literal["bunny_conf"]
    conf: str
    source: str
    target: str


class RelationsDataset(_PairDataset):
    """A CARMEN log and its relations file (Kümmerle et al. 2009): one pair per relation."""

    kind: Literal["relations"]
    log: str
    relations: str
    max_dt: float = Field(5.0, gt=0, description="Relations with t2 - t1 <= max_dt (s).")
    min_dt: float = Field(0.0, ge=0, description="... and t2 - t1 > min_dt (s): loop closures.")
    every: int = Field(1, ge=1, description="Every every-th relation.")
    max_range: float = Field(50.0, gt=0, description="The scanner's no-return range (m).")


class SimulatedPairDataset(_PairDataset):
    """``registration.simulate.lidar_pair``: exact ground truth."""

    kind: Literal["simulated_pair"]
    seed: int = 0
    beams: int = Field(64, ge=1)
    cols: int = Field(1800, ge=1)
    noise: float = Field(0.01, ge=0)
    motion: list[float] | None = Field(None, min_length=6, max_length=6,
                                       description="Twist (tx, ty, tz, rx, ry, rz) of the source scan.")


View = Annotated[list[float], Field(min_length=2, max_length=2)]
"""A view ``[azimuth_deg, elevation_deg]`` of a simulated object."""


class SimulatedObjectsDataset(_PairDataset):
    """``registration.simulate.objects``: turntable scans of random objects, exact ground truth."""

    kind: Literal["simulated_objects"]
    seed: int = Field(0, description="First object seed when objects is a count.")
    objects: list[int] | Annotated[int, Field(ge=1)] = Field(
        3, description="Object seeds, or how many (seeds seed, seed + 1, ...).")
    views: list[View] | None = Field(
        None, min_length=2, description="[azimuth, elevation] of each scan (degrees; default: eight views 45 deg "
                                        "apart at elevation 0 and two at +40 deg).")
    pairs: Literal["neighbours", "all"] = Field(
        "neighbours", description="Each view with the views within max_view_angle (both directions), or all.")
    max_view_angle: float = Field(60.0, gt=0, le=180, description="Neighbour views (degrees).")
    min_overlap: float = Field(0.3, ge=0, le=1, description="Pairs with a smaller overlap are left out.")
    distance: float = Field(0.6, gt=0, description="Scanner to object centre (m).")
    spacing: float = Field(0.0005, gt=0, description="Point spacing on the object (m).")
    noise: float = Field(0.0001, ge=0, description="Range noise (m).")


class SimulatedRoomsDataset(_PairDataset):
    """``registration.simulate.rooms``: depth frames or fragments in random furnished rooms, exact truth."""

    kind: Literal["simulated_rooms"]
    seed: int = Field(0, description="First room seed when rooms is a count.")
    rooms: list[int] | Annotated[int, Field(ge=1)] = Field(
        3, description="Room seeds, or how many (seeds seed, seed + 1, ...).")
    pairs_per_room: int = Field(4, ge=1)
    sensor: Literal["frame", "fragment"] = Field("frame", description="Single depth frames or fused fragments.")
    overlap: list[Annotated[float, Field(ge=0, le=1)]] = Field(
        [0.3, 0.6], min_length=2, max_length=2, description="[lo, hi]: the accepted overlap of a pair.")
    width: int = Field(160, ge=8, description="Depth image width (pixels).")
    height: int = Field(120, ge=6, description="Depth image height (pixels).")
    n_frames: int = Field(10, ge=1, description="Frames per fragment.")
    fusion_voxel: float = Field(0.01, gt=0, description="Voxel of a fragment's fusion (m).")

    @field_validator("overlap")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if v[0] > v[1]:
            raise PydanticCustomError("overlap_range", "overlap is [lo, hi] with lo <= hi, not {value}",
                                      {"value": v})
        return v


PAIR_DATASETS: dict[str, type[BaseModel]] = {
    "pair": PairFilesDataset, "bunny_conf": BunnyConfDataset, "relations": RelationsDataset,
    "simulated_pair": SimulatedPairDataset, "simulated_objects": SimulatedObjectsDataset,
    "simulated_rooms": SimulatedRoomsDataset,
}
PairDataset = Annotated[
    PairFilesDataset | BunnyConfDataset | RelationsDataset | SimulatedPairDataset | SimulatedObjectsDataset
    | SimulatedRoomsDataset,
    _by_kind(PAIR_DATASETS, "pair", "a pairs study"),
]


# ----------------------------------------------------------------------------- sequence datasets
class _SequenceDataset(_Dataset):
    init: Literal["odometry", "constant_velocity", "identity"] | None = Field(
        None, description="Initial guess of each frame (default: odometry where there is one, else "
                          "constant velocity).")
    frames: int | None = Field(None, ge=2, description="At most this many frames (default: all).")
    rpe_delta: float | None = Field(None, gt=0, description="RPE distance (m; default: the study's).")


class CarmenDataset(_SequenceDataset):
    """A CARMEN log, scans ``start``, ``start + step``, ..."""

    kind: Literal["carmen"]
    log: str
    relations: str | None = Field(None, description="Kümmerle et al. (2009) relations to score as well.")
    start: int = Field(0, ge=0)
    step: int = Field(1, ge=1)
    max_range: float = Field(50.0, gt=0, description="The scanner's no-return range (m).")


class SimulateSpec(_Strict):
    """Keyword arguments of ``registration.studies.sequences.simulate_sequence``."""

    frames: int = Field(20, ge=2)
    seed: int = 0
    step: float = Field(1.0, gt=0, description="Distance between frames (m).")
    yaw_amplitude_deg: float = 6.0
    beams: int = Field(32, ge=1)
    cols: int = Field(900, ge=1)
    noise: float = Field(0.01, ge=0)
    rate_hz: float = Field(10.0, gt=0)


class FolderDataset(_SequenceDataset):
    """A folder of clouds in frame order with ``poses.txt`` (KITTI), simulated with ``simulate``."""

    kind: Literal["folder"]
    path: str | None = None
    simulate: SimulateSpec | None = None

    @model_validator(mode="after")
    def _path_or_simulate(self):
        if self.path is None and self.simulate is None:
            raise PydanticCustomError("missing_key", "a folder dataset needs path or simulate (or both)")
        return self


SEQUENCE_DATASETS: dict[str, type[BaseModel]] = {"carmen": CarmenDataset, "folder": FolderDataset}
SequenceDataset = Annotated[CarmenDataset | FolderDataset, _by_kind(SEQUENCE_DATASETS, None, "a sequence study")]


# ----------------------------------------------------------------------------- the file
class _StudyFile(_Strict):
    name: Name | None = Field(None, description="Output folder name (default: the file's stem).")
    description: str | None = None
    seed: int = Field(0, description="Base seed of every initial guess.")
    samples: int = Field(5, ge=1, description="Initial guesses per pair and level.")
    threads: int = Field(1, ge=1, description="Threads per run, for every library.")
    levels: dict[str, PerturbationLevel] | None = Field(
        None, description="Perturbation levels (default: one level 'none' without perturbation).")
    success: SuccessThresholds | None = None
    methods: list[Method] = Field(min_length=1)
    rpe_delta: float = Field(1.0, gt=0, description="RPE distance of sequence studies (m).")
    diagnostics: dict[str, Any] | None = Field(None, description="Accepted for compatibility; unused.")

    _names = field_validator("methods")(_unique_names)


class PairsStudyFile(_StudyFile):
    """A pairs study (``registration.studies.pairs``)."""

    kind: Literal["pairs"] = "pairs"
    datasets: list[PairDataset] = Field(min_length=1)

    _dataset_names = field_validator("datasets")(_unique_names)


class SequenceStudyFile(_StudyFile):
    """A sequence study (``registration.studies.sequences``)."""

    kind: Literal["sequence"]
    datasets: list[SequenceDataset] = Field(min_length=1)

    _dataset_names = field_validator("datasets")(_unique_names)


STUDY_KINDS: dict[str, type[BaseModel]] = {"pairs": PairsStudyFile, "sequence": SequenceStudyFile}
StudyFile = Annotated[PairsStudyFile | SequenceStudyFile, _by_kind(STUDY_KINDS, "pairs", "a study")]
_STUDY_FILE = TypeAdapter(StudyFile)


def validate_study_file(raw: dict) -> PairsStudyFile | SequenceStudyFile:
    """Validate the mapping of a study file (``x-`` keys dropped first).

    Raises
    ------
    pydantic.ValidationError
    """
    return _STUDY_FILE.validate_python({k: v for k, v in raw.items() if not str(k).startswith("x-")})


# ----------------------------------------------------------------------------- loading
@dataclass
class Study:
    """A parsed study file.

    Attributes
    ----------
    path : Path
        The YAML file.
    name, kind : str
        The study's name (output folder) and ``pairs`` or ``sequence``.
    seed, samples, threads : int
        Base seed, initial guesses per pair and level, threads per run.
    levels : list of Level
        Perturbation levels, by increasing magnitude.
    success : dict
        ``{"t_ok": m, "r_ok": deg}``.
    datasets, methods : list of dict
        As in the file, with ``_base`` (the study's folder, against which relative paths resolve).
    raw : dict
        The whole file.
    rpe_delta : float
        RPE distance of a sequence study (m).
    model : PairsStudyFile or SequenceStudyFile
        The validated file.
    """

    path: Path
    name: str
    kind: str
    seed: int
    samples: int
    threads: int
    levels: list[Level]
    success: dict
    datasets: list[dict]
    methods: list[dict]
    raw: dict = field(default_factory=dict)
    rpe_delta: float = 1.0
    model: PairsStudyFile | SequenceStudyFile | None = None


def study_path(path: str | Path) -> Path:
    """The study file ``path``, or the bundled study of that name (``aces_2d``: no folder, no extension).

    Raises
    ------
    StudyError
        When neither exists.
    """
    p = Path(path)
    if not os.path.isfile(p) and not p.suffix and len(p.parts) == 1:
        p = resources.study(p.name) or p
    if not os.path.isfile(p):
        raise StudyError(f"{path}: study file not found (bundled studies: {', '.join(resources.studies())})")
    return p


def _read(p: Path) -> dict:
    # read_yaml_mapping refuses alias bombs and recursive documents before anything is built: the
    # models accept free-form values (options, diagnostics) that json.dumps would then expand
    return read_yaml_mapping(p, "a study file holds a mapping", StudyError)


def _check_our_configs(study: Study) -> None:
    """Each of our methods' configuration must validate on each dataset it runs on."""
    for ds in study.datasets:
        for m in study.methods:
            rm = method_for(m, ds["name"])
            if rm is None or "baseline" in rm:
                continue
            try:
                our_config(rm, study.threads)
            except RegistrationError as exc:
                raise StudyError(f"{study.path}: method {m['name']} on {ds['name']}: {exc}") from None


def load_study(path: str | Path) -> Study:
    """Read and check a study file.

    Parameters
    ----------
    path : path
        The YAML file, or the name of a bundled study (``registration.resources.studies()``).
        Relative dataset paths are taken from the file's folder.

    Returns
    -------
    Study

    Raises
    ------
    StudyError
        Missing file, invalid YAML, a key the models reject (unknown, missing, wrong type or kind;
        the message names its path), duplicate names, an unknown baseline, or a configuration of
        ours that does not validate.
    """
    p = study_path(path)
    raw = _read(p)
    try:
        model = validate_study_file(raw)
    except ValidationError as exc:
        raise StudyError(validation_message(exc, str(p), "study file")) from None
    base = str(p.resolve().parent)
    study = Study(
        path=p, name=model.name or p.stem, kind=model.kind, seed=model.seed, samples=model.samples,
        threads=model.threads,
        levels=parse_levels(raw.get("levels") or {"none": {"translation": 0.0, "rotation_deg": 0.0}}),
        success={"t_ok": 0.1, "r_ok": 1.0, **(raw.get("success") or {})},
        datasets=[dict(d, _base=base) for d in raw["datasets"]], methods=[dict(m) for m in raw["methods"]],
        raw=raw, rpe_delta=model.rpe_delta, model=model,
    )
    _check_our_configs(study)
    return study
