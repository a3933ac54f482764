"""Recorded traces of what the feature SLAM is given, with the ground truth beside it, and their
offline replay: the feature CML as a library others can run on their own logs.

A trace holds, for every step of one episode (step 0 is the reset: no motion, the first scan),
exactly the arguments of ``FeatureSLAM.step``: the odometry increment ``u`` (3,) [dx, dy, dtheta]
(m, m, rad; previous robot frame) and its covariance ``Q`` (3, 3); the scan ``z`` (m, 2)
[range (m), bearing (rad, robot frame, counter-clockwise from the heading)] with its bars
``attrs`` (m, 2) [bar angle relative to the heading (rad, mod pi), bar length (m); zeros for
point landmarks]; the sensor noise ``R`` (2, 2) of every observation, or each observation's own
(m, 2, 2); the bumper (``bumped``, and its contact
directions, unit vectors in the robot frame); and the pose the SLAM starts at. Ground truth, when
the trace has it (a simulated one does, a real robot's log may not): the true id of every
observation (-1 clutter; needed by ``association="known"``), the true pose at every step, and the
true feature positions.

File format (``SLAMTrace.save`` / ``SLAMTrace.load``): one ``.npz`` (numpy's zip of ``.npy``
arrays, read with ``allow_pickle=False``: loading runs no code from the file) with

| array | shape | meaning |
| --- | --- | --- |
| ``format`` | () str | ``"slam_gym.slam_trace/1"`` |
| ``meta`` | () str | JSON: ``start_pose`` [x, y, theta], ``R`` 2x2, ``config`` (the ``FeatureSLAMConfig`` as nested dicts, or null; one without ``invariant_ekf`` is read with it False, the filter it ran), ``seed`` (the SLAM's random seed, or null), free-form ``source`` |
| ``u`` | (T, 3) | odometry increments, row 0 zeros (the reset) |
| ``Q`` | (T, 3, 3) | their covariances |
| ``bumped`` | (T,) bool | the bumper was pressed during the step |
| ``scan_offsets`` | (T + 1,) int | step k's observations are rows ``scan_offsets[k]:scan_offsets[k + 1]`` |
| ``z``, ``attrs`` | (M, 2) | all observations, step after step |
| ``contact_offsets`` | (T + 1,) int | step k's contact directions are rows ``contact_offsets[k]:contact_offsets[k + 1]`` |
| ``contacts`` | (K, 2) | the bumper's contact directions at the end of each step |
| ``R_obs`` (optional) | (M, 2, 2) | each observation's own sensor noise (else ``meta`` ``R`` for all) |
| ``true_ids`` (optional) | (M,) int | the true feature of each observation, -1 clutter |
| ``true_pose`` (optional) | (T, 3) | the true pose after each step |
| ``true_features`` (optional) | (F, 2) | the true feature positions (indexed by ``true_ids``) |

``replay(trace)`` reruns the filter on it; with the trace's own configuration and seed it gives the
live run's estimates exactly (``tests/test_slam_trace.py``).
"""

from __future__ import annotations

import json
import math
import os
import stat
import time
import tokenize
import zipfile
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from slam_gym import metrics
from slam_gym.atomic_file import write_atomically
from slam_gym.ground_truth import FeatureTruth
from slam_gym.validation import integer, plain

# What a damaged or foreign zip raises while it is read: an encrypted member (RuntimeError), a
# compression method zipfile lacks (NotImplementedError, a RuntimeError), an .npy header cut short
# (tokenize.TokenError), besides the usual I/O and format errors.
_UNREADABLE = (OSError, zipfile.BadZipFile, EOFError, zlib.error, RuntimeError, tokenize.TokenError)

FORMAT = "slam_gym.slam_trace/1"
_REQUIRED = ("format", "meta", "u", "Q", "bumped", "scan_offsets", "z", "attrs", "contact_offsets", "contacts")
_OPTIONAL = ("R_obs", "true_ids", "true_pose", "true_features")
MAX_BYTES = 4 << 30  # 40 bytes an observation: a day at 10 Hz with 100 a scan is ~3.5 GB


@dataclass
class SLAMInput:
    """What the feature SLAM is given in one step (the arguments of ``FeatureSLAM.step``; ``R``
    None: the trace's shared noise), and the ground truth of that step."""

    u: np.ndarray
    Q: np.ndarray
    z: np.ndarray
    attrs: np.ndarray
    bumped: bool
    contacts: np.ndarray
    true_ids: np.ndarray | None = None
    true_pose: np.ndarray | None = None
    R: np.ndarray | None = None  # (m, 2, 2) this step's own per-observation noise


@dataclass
class SLAMTrace:
    """One episode of SLAM inputs (module docstring). ``steps[0]`` is the reset."""

    start_pose: np.ndarray
    R: np.ndarray
    steps: list = field(default_factory=list)
    config: dict | None = None
    seed: int | None = None
    true_features: np.ndarray | None = None
    source: dict = field(default_factory=dict)

    @property
    def has_truth(self) -> bool:
        """Whether every step carries true ids and true poses (what the error metrics need)."""
        return bool(self.steps) and all(s.true_ids is not None and s.true_pose is not None for s in self.steps)

    # ------------------------------------------------------------------ file
    def save(self, path: str) -> None:
        """Write the trace as one ``.npz`` file (temporary file, then rename: never half-written).
        A trace that ``load`` would refuse (a step's shapes, non-finite values, offsets, meta), or
        whose ground truth (``true_ids``, ``true_pose``) some steps hold and others not, raises
        ``ValueError`` naming the step and what is wrong, and nothing is written."""
        steps = [_checked_step(k, s) for k, s in enumerate(self.steps)]
        scan_offsets = np.concatenate([[0], np.cumsum([len(s.z) for s in steps])]).astype(np.int64)
        contact_offsets = np.concatenate([[0], np.cumsum([len(s.contacts) for s in steps])]).astype(np.int64)
        try:
            meta = {"start_pose": [float(v) for v in np.asarray(self.start_pose, float).reshape(-1)],
                    "R": np.asarray(self.R, float).tolist(), "config": plain(self.config), "seed": plain(self.seed),
                    "source": plain(self.source)}
            text = json.dumps(meta, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"the trace's start_pose, R, config, seed or source cannot be stored ({exc})") from None
        arrays = {
            "format": np.array(FORMAT), "meta": np.array(text),
            "u": np.array([s.u for s in steps], dtype=float).reshape(-1, 3),
            "Q": np.array([s.Q for s in steps], dtype=float).reshape(-1, 3, 3),
            "bumped": np.array([s.bumped for s in steps], dtype=bool),
            "scan_offsets": scan_offsets,
            "z": _stack([s.z for s in steps]), "attrs": _stack([s.attrs for s in steps]),
            "contact_offsets": contact_offsets, "contacts": _stack([s.contacts for s in steps]),
        }
        if any(s.R is not None for s in steps):
            shared = np.asarray(self.R, float)
            arrays["R_obs"] = np.concatenate(
                [np.broadcast_to(shared if s.R is None else s.R, (len(s.z), 2, 2)) for s in steps]
            ).reshape(-1, 2, 2)
        for name in ("true_ids", "true_pose"):
            given = [getattr(s, name) is not None for s in steps]
            if any(given) and not all(given):
                # the format stores the ground truth of every step or of none: refuse to drop it
                raise ValueError(f"step {given.index(False)} has no {name} though step {given.index(True)} has: "
                                 f"a trace holds the {name} of every step or of none")
        if steps and steps[0].true_ids is not None:
            arrays["true_ids"] = np.concatenate([s.true_ids for s in steps])
        if steps and steps[0].true_pose is not None:
            arrays["true_pose"] = np.array([s.true_pose for s in steps], dtype=float).reshape(-1, 3)
        if self.true_features is not None:
            arrays["true_features"] = np.asarray(self.true_features, dtype=float).reshape(-1, 2)
        self._from_arrays(arrays)  # what load would refuse is refused here, before anything is written
        write_atomically(path, lambda fh: np.savez_compressed(fh, **arrays))

    @classmethod
    def load(cls, path: str, max_bytes: int = MAX_BYTES) -> "SLAMTrace":
        """Read a trace written by ``save`` (or by anyone following the module's format). A file
        that is not such a trace, or whose arrays would take more than ``max_bytes`` (counted
        from the zip directory and from each array's header, before any array is read), raises
        ``ValueError`` naming the file and what is wrong."""
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
        try:
            # not blocking: a named pipe opened for reading would wait for a writer
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
                         | getattr(os, "O_NOCTTY", 0))
        except OSError as exc:
            raise ValueError(f"{path}: cannot be read as a .npz file ({exc})") from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                # a device or a pipe: a zip's directory is looked for at its end, which may never come
                raise ValueError(f"{path}: not a regular file, so not a .npz file")
            fh = os.fdopen(fd, "rb")
        except BaseException:
            os.close(fd)
            raise
        # One open file for the checks and the arrays: a file swapped in between is never read.
        with fh:
            try:
                with zipfile.ZipFile(fh) as archive:
                    # the directory's sizes first: the headers are read only from a zip that passes
                    counts = (lambda: sum(info.file_size for info in archive.infolist()),
                              lambda: _declared_bytes(archive))
                    for count in counts:
                        size = count()
                        if size > max_bytes:
                            raise MemoryError(f"{path}: its arrays take {size} bytes, more than max_bytes={max_bytes}")
            except MemoryError as exc:
                raise ValueError(str(exc)) from None
            except ValueError as exc:
                raise ValueError(f"{path}: not a slam_gym SLAM trace ({exc})") from None
            except _UNREADABLE as exc:
                raise ValueError(f"{path}: cannot be read as a .npz file ({exc})") from None
            try:
                fh.seek(0)
                with np.load(fh, allow_pickle=False) as data:
                    missing = [k for k in _REQUIRED if k not in data.files]
                    if missing:
                        raise ValueError(f"missing arrays {missing}")
                    arrays = {k: data[k] for k in _REQUIRED + _OPTIONAL if k in data.files}
            except ValueError as exc:
                raise ValueError(f"{path}: not a slam_gym SLAM trace ({exc})") from None
            except _UNREADABLE as exc:
                raise ValueError(f"{path}: cannot be read as a .npz file ({exc})") from None
        try:
            return cls._from_arrays(arrays)
        except (ValueError, TypeError, KeyError, OverflowError) as exc:
            raise ValueError(f"{path}: {exc}") from None

    @classmethod
    def _from_arrays(cls, a: dict) -> "SLAMTrace":
        from slam_gym.slam import sensor_noise

        if str(a["format"]) != FORMAT:
            raise ValueError(f"format {str(a['format'])!r}, expected {FORMAT!r}")
        try:
            meta = json.loads(str(a["meta"]))
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"meta is not valid JSON ({type(exc).__name__}: {str(exc)[:200]})") from None
        if not isinstance(meta, dict):
            raise ValueError("meta is not a JSON object")
        if not isinstance(meta.get("source") or {}, dict):
            raise ValueError("meta source must be a JSON object or null")
        if meta.get("config") is not None and not isinstance(meta["config"], dict):
            raise ValueError("meta config must be a JSON object of FeatureSLAMConfig fields or null")
        if meta.get("config") is not None:
            # A configuration recorded before FeatureSLAMConfig had invariant_ekf ran the
            # first-estimate EKF, which the field's default no longer gives.
            meta["config"].setdefault("invariant_ekf", False)
        u, Q, bumped = np.asarray(a["u"], float), np.asarray(a["Q"], float), np.asarray(a["bumped"])
        if bumped.dtype != bool:
            raise ValueError(f"bumped must be booleans, got {bumped.dtype}")
        T = len(u)
        _check_shape("u", u, (T, 3))
        _check_shape("Q", Q, (T, 3, 3))
        _check_shape("bumped", bumped, (T,))
        z, attrs, contacts = (np.asarray(a[k], float) for k in ("z", "attrs", "contacts"))
        scan_offsets = _offsets("scan_offsets", a["scan_offsets"], T, len(z))
        contact_offsets = _offsets("contact_offsets", a["contact_offsets"], T, len(contacts))
        _check_shape("z", z, (len(z), 2))
        _check_shape("attrs", attrs, (len(z), 2))
        _check_shape("contacts", contacts, (len(contacts), 2))
        for name, value in (("u", u), ("Q", Q), ("z", z), ("attrs", attrs), ("contacts", contacts)):
            if not np.isfinite(value).all():
                raise ValueError(f"{name} holds non-finite values")
        R_obs = a.get("R_obs")
        if R_obs is not None:
            R_obs = np.asarray(R_obs, float)
            _check_shape("R_obs", R_obs, (len(z), 2, 2))
            if not np.isfinite(R_obs).all():
                raise ValueError("R_obs holds non-finite values")
        true_ids = a.get("true_ids")
        if true_ids is not None:
            true_ids = np.asarray(true_ids)
            if true_ids.shape != (len(z),) or not np.issubdtype(true_ids.dtype, np.integer):
                raise ValueError(f"true_ids must be {len(z)} integers, got shape {true_ids.shape} {true_ids.dtype}")
        true_pose = a.get("true_pose")
        if true_pose is not None:
            true_pose = np.asarray(true_pose, float)
            _check_shape("true_pose", true_pose, (T, 3))
            if not np.isfinite(true_pose).all():
                raise ValueError("true_pose holds non-finite values")
        true_features = a.get("true_features")
        if true_features is not None:
            true_features = np.asarray(true_features, float)
            _check_shape("true_features", true_features, (len(true_features), 2))
            if not np.isfinite(true_features).all():
                raise ValueError("true_features holds non-finite values")
            if true_ids is not None and len(true_ids) and true_ids.max() >= len(true_features):
                raise ValueError("true_ids name features that true_features does not hold")
        if true_ids is not None and len(true_ids) and true_ids.min() < -1:
            raise ValueError(f"true_ids must be feature indices or -1 (clutter), got {int(true_ids.min())}")
        start_pose, R = (_meta_array(meta, key) for key in ("start_pose", "R"))
        _check_shape("meta start_pose", start_pose, (3,))
        _check_shape("meta R", R, (2, 2))
        if not (np.isfinite(start_pose).all() and np.isfinite(R).all()):
            raise ValueError("meta start_pose or R holds non-finite values")
        for name, noise in (("meta R", R), ("R_obs", R_obs)):
            if noise is not None and len(noise):
                try:
                    sensor_noise.checked(noise, len(noise) if noise.ndim == 3 else 0)
                except ValueError as exc:
                    raise ValueError(f"{name}: {exc}") from None
        if len(contacts) and np.abs(np.hypot(contacts[:, 0], contacts[:, 1]) - 1.0).max() > 1e-6:
            raise ValueError("contacts must be unit vectors (the directions into the walls)")
        seed = meta.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ValueError(f"meta seed {seed!r} must be a non-negative integer or null")
        steps = []
        for k in range(T):
            rows = slice(scan_offsets[k], scan_offsets[k + 1])
            steps.append(SLAMInput(u[k], Q[k], z[rows], attrs[rows], bool(bumped[k]),
                                   contacts[contact_offsets[k]:contact_offsets[k + 1]],
                                   None if true_ids is None else true_ids[rows],
                                   None if true_pose is None else np.asarray(true_pose[k], float),
                                   None if R_obs is None else R_obs[rows]))
        return cls(start_pose, R, steps, meta.get("config"), seed, true_features, meta.get("source") or {})


def _declared_bytes(archive: zipfile.ZipFile) -> int:
    """The bytes the ``.npy`` members' headers declare (shape x item size): what loading them
    would allocate, whatever their compressed size. Object arrays are refused (they need pickle)."""
    total = 0
    for info in archive.infolist():
        # numpy serves a member "u" as the array u too: every member is counted, and must be one
        if not info.filename.endswith(".npy"):
            raise ValueError(f"member {info.filename!r} is not a .npy array")
        with archive.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, dtype = read(fh, max_header_size=10_000)
        if dtype.hasobject:
            raise ValueError(f"{info.filename} is an object array (loading it would need pickle)")
        if any(not isinstance(n, int) or n < 0 for n in shape):
            raise ValueError(f"{info.filename} declares the shape {shape}")
        total += math.prod(shape) * dtype.itemsize
    return total


def _checked_step(k: int, s: SLAMInput) -> SLAMInput:
    """Step ``k`` of a trace to save, with float arrays of its documented shapes (``attrs`` None:
    zeros, point landmarks; ``contacts`` None: none; one ``R`` (2, 2) for the step: one per
    observation), or a ``ValueError`` naming the step and the field."""
    from slam_gym.slam.inputs import checked_flag, checked_ids, floats

    def shaped(name, value, rows=None, shape=()):
        # rows: None (exactly ``shape``), "any" (any number of rows of ``shape``) or a count
        out = floats(name, value)
        if rows is not None and out.size == 0:
            out = out.reshape((0, *shape))
        expected = shape if rows is None else ((len(out) if out.ndim and rows == "any" else rows), *shape)
        if out.shape != expected:
            raise ValueError(f"{name} has shape {out.shape}, expected {expected}")
        return out

    try:
        z = shaped("z", np.zeros((0, 2)) if s.z is None else s.z, "any", (2,))
        m = len(z)
        R = None
        if s.R is not None:
            R = shaped("R", s.R, shape=(2, 2)) if np.shape(s.R) == (2, 2) else shaped("R", s.R, m, (2, 2))
            R = np.broadcast_to(R, (m, 2, 2)) if R.ndim == 2 else R
        return SLAMInput(shaped("u", s.u, shape=(3,)), shaped("Q", s.Q, shape=(3, 3)), z,
                         np.zeros((m, 2)) if s.attrs is None else shaped("attrs", s.attrs, m, (2,)),
                         checked_flag("bumped", s.bumped),
                         np.zeros((0, 2)) if s.contacts is None else shaped("contacts", s.contacts, "any", (2,)),
                         None if s.true_ids is None else checked_ids("true_ids", s.true_ids, m),
                         None if s.true_pose is None else shaped("true_pose", s.true_pose, shape=(3,)), R)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"trace step {k}: {exc}") from None


def _stack(blocks: list) -> np.ndarray:
    return np.concatenate([np.asarray(b, float).reshape(-1, 2) for b in blocks]) if blocks else np.zeros((0, 2))


def _meta_array(meta: dict, key: str) -> np.ndarray:
    """``meta[key]`` as a float array; ``ValueError`` naming it when it holds no numbers (a dict, a
    word, an int beyond the float range)."""
    try:
        return np.asarray(meta.get(key), float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"meta {key} must hold numbers ({exc})") from None


def _check_shape(name: str, value: np.ndarray, shape: tuple) -> None:
    if value.shape != shape:
        raise ValueError(f"{name} has shape {value.shape}, expected {shape}")


def _offsets(name: str, offsets, steps: int, rows: int) -> np.ndarray:
    offsets = np.asarray(offsets)
    if np.issubdtype(offsets.dtype, np.unsignedinteger) and offsets.size and offsets.max() <= np.iinfo(np.int64).max:
        offsets = offsets.astype(np.int64)  # unsigned differences wrap instead of going negative
    if (offsets.shape != (steps + 1,) or not np.issubdtype(offsets.dtype, np.signedinteger) or offsets[0] != 0
            or np.any(np.diff(offsets) < 0) or offsets[-1] != rows):
        raise ValueError(f"{name} must be {steps + 1} non-decreasing integers from 0 to {rows}")
    return offsets


# ---------------------------------------------------------------------------------------- replay
@dataclass
class ReplayResult:
    """The filter's estimates over a replayed trace, and what can be said of them."""

    poses: np.ndarray  # (T, 3) the pose estimate after each step
    covariances: np.ndarray  # (T, 3, 3)
    summary: dict  # see ``replay``
    lost: np.ndarray  # (T,) bool: the filter believed itself lost after the step
    relocalized: np.ndarray  # (T,) bool: the step relocated the filter
    paired_handles: list  # per step, (k,) the handles of the features its pairings paired
    paired_wrong: list  # per step, (k,) bool: which of them were wrong (ground truth; all False without)
    features_created: np.ndarray  # (T,) int: features created up to the step (handles below it)

    @property
    def pairings(self) -> np.ndarray:
        """(T,) int: each step's pairings."""
        return np.array([len(h) for h in self.paired_handles], dtype=np.intp)

    @property
    def wrong_pairings(self) -> np.ndarray:
        """(T,) int: each step's wrong pairings (ground truth; 0 without)."""
        return np.array([np.count_nonzero(w) for w in self.paired_wrong], dtype=np.intp)


def _checked_truth(trace: SLAMTrace) -> tuple[list, list, np.ndarray | None]:
    """The ground truth of an in-memory trace, checked as ``load`` checks a file's and in the
    arrays the metrics take: each step's ``true_ids`` (int64, one per observation, in [-1, N)),
    ``true_pose`` (3 finite floats) and ``true_features`` ((N, 2) finite floats, or None); else
    ``ValueError`` naming the step and the field. Ids may come as integral floats or a list."""
    from slam_gym.slam.inputs import checked_ids

    features = None
    if trace.true_features is not None:
        features = np.asarray(trace.true_features, dtype=float)
        if features.ndim != 2 or features.shape[1] != 2 or not np.isfinite(features).all():
            raise ValueError(f"true_features must be finite (N, 2) positions, got shape {features.shape}")
    ids_per_step, poses = [], []
    for k, s in enumerate(trace.steps):
        try:
            m = np.asarray(s.z).shape[0] if np.size(s.z) else 0
            ids = checked_ids("true_ids", s.true_ids, m)
            if features is not None and len(ids) and ids.max() >= len(features):
                raise ValueError(f"true_ids name feature {int(ids.max())}, beyond the {len(features)} true_features")
            pose = np.asarray(s.true_pose, dtype=float)
            if pose.shape != (3,) or not np.isfinite(pose).all():
                raise ValueError(f"true_pose must be 3 finite numbers, got shape {pose.shape}")
        except (TypeError, ValueError) as exc:
            raise ValueError(f"trace step {k}: {exc}") from None
        ids_per_step.append(ids)
        poses.append(pose)
    return ids_per_step, poses, features


def replay(trace: SLAMTrace, config=None, seed: int | None = None) -> ReplayResult:
    """Run ``FeatureSLAM`` over ``trace``: with its recorded configuration and seed unless
    ``config`` (a ``FeatureSLAMConfig`` or a nested dict) or ``seed`` is given. A config of
    another type (``TypeError``), a seed that is no non-negative integer, and ground truth that
    ``load`` would refuse in a file (ids beyond ``true_features``, a pose not of three finite
    numbers; ``ValueError`` naming the step) are refused before the filter runs.

    ``summary``: ``steps``, ``n_features`` (confirmed, at the end), ``lost_steps`` and ``losses`` (steps the
    filter believed itself lost, and how many times it lost track), ``relocations``, ``ms_per_step``,
    ``features_merged`` (duplicates merged), ``noise_scale`` (the learnt scale of the sensor noise's
    variance at the end, ``NoiseAdaptationConfig``) and, with candidates, ``candidates_promoted`` /
    ``_merged`` / ``_dropped`` (``slam.candidates``);
    with ground truth also ``map_error`` (m, RMS over the confirmed features born from true ones),
    ``n_duplicate_features``, ``wrong_pairings_percent`` (pairings with a feature created from
    another true feature more than ``ground_truth.COINCIDENT_DISTANCE`` away, or from clutter, when
    the trace holds the true features; else from another id), ``pose_error_mean`` / ``_max`` /
    ``_final`` (m), ``nees_median`` / ``nees_p90`` (pose NEES) and ``invariant_nees_median`` /
    ``_p90`` (the NEES of the invariant error, ``metrics.invariant_nees``: what stays chi-square
    under a large heading error)."""
    from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig

    if config is None:
        config = FeatureSLAMConfig.from_dict(trace.config) if trace.config is not None else FeatureSLAMConfig()
    elif isinstance(config, dict):
        config = FeatureSLAMConfig.from_dict(config)
    elif not isinstance(config, FeatureSLAMConfig):
        raise TypeError(f"config must be a FeatureSLAMConfig, a dict of its fields or None, "
                        f"got {type(config).__name__}")
    if seed is not None:
        seed = integer("seed", seed, 0, any_size=True)
    elif trace.seed is not None:
        seed = integer("trace seed", trace.seed, 0, any_size=True)
    true_ids, true_poses, true_features = _checked_truth(trace) if trace.has_truth else (None, None, None)
    known = config.association == "known"
    if known and any(s.true_ids is None for s in trace.steps):
        raise ValueError("association='known' needs the trace's true_ids")
    rng = np.random.default_rng(seed)
    slam = FeatureSLAM(config, rng)
    slam.reset(trace.start_pose)
    truth = FeatureTruth(true_features) if trace.has_truth else None
    poses, covariances, nees, nees_invariant, errors, lost, relocalized = [], [], [], [], [], [], []
    paired_handles, paired_wrong, created = [], [], np.zeros(len(trace.steps), np.intp)
    lost_steps = losses = relocations = 0
    was_lost = False
    start = time.perf_counter()
    for k, s in enumerate(trace.steps):
        try:
            report = slam.step(s.u, s.Q, s.z, s.attrs, trace.R if s.R is None else s.R,
                               known_ids=s.true_ids if known else None, bumped=s.bumped, contacts=s.contacts)
        except ValueError as exc:
            raise ValueError(f"trace step {k}: {exc}") from None
        poses.append(report.pose)
        covariances.append(report.pose_cov)
        lost.append(report.lost)
        relocalized.append(report.relocalized)
        lost_steps += report.lost
        losses += report.lost and not was_lost
        was_lost = report.lost
        relocations += report.relocalized
        paired_handles.append(report.observation_handles[report.associations >= 0])
        created[k] = slam.table.next_handle
        paired_wrong.append(np.zeros(len(paired_handles[-1]), bool) if truth is None
                            else truth.observe_pairings(report, true_ids[k]))
        if truth is not None:
            err = metrics.pose_error(report.pose, true_poses[k])
            errors.append(math.hypot(err[0], err[1]))
            nees.append(metrics.nees(err, report.pose_cov))
            nees_invariant.append(metrics.invariant_nees(report.pose, true_poses[k], report.pose_cov))
    elapsed = time.perf_counter() - start
    summary = {"steps": len(trace.steps), "n_features": int(report.feature_confirmed.sum()) if trace.steps else 0,
               "lost_steps": int(lost_steps), "losses": int(losses), "relocations": int(relocations),
               "ms_per_step": 1e3 * elapsed / max(len(trace.steps), 1),
               "features_merged": 0 if slam.merger is None else slam.merger.n_merged,
               "noise_scale": slam.noise.scale}
    if slam.candidates is not None:
        summary.update(candidates_promoted=slam.candidates.n_promoted, candidates_merged=slam.candidates.n_merged,
                       candidates_dropped=slam.candidates.n_dropped)
    if truth is not None and trace.steps:
        summary.update(pose_error_mean=float(np.mean(errors)), pose_error_max=float(np.max(errors)),
                       pose_error_final=float(errors[-1]), nees_median=float(np.median(nees)),
                       nees_p90=float(np.percentile(nees, 90)),
                       invariant_nees_median=float(np.median(nees_invariant)),
                       invariant_nees_p90=float(np.percentile(nees_invariant, 90)),
                       wrong_pairings_percent=100.0 * sum(int(np.count_nonzero(w)) for w in paired_wrong)
                       / max(sum(len(h) for h in paired_handles), 1))
        if true_features is not None:
            view = truth.map_view(report, true_features)
            summary.update(map_error=metrics.map_rmse(view.positions, view.true_positions),
                           n_duplicate_features=metrics.n_duplicates(view.true_ids))
    return ReplayResult(np.array(poses).reshape(-1, 3), np.array(covariances).reshape(-1, 3, 3), summary,
                        np.array(lost, dtype=bool), np.array(relocalized, dtype=bool), paired_handles, paired_wrong,
                        created)


def config_as_dict(config) -> dict:
    """A ``FeatureSLAMConfig`` as the nested dict a trace stores (tuples as lists)."""
    return json.loads(json.dumps(plain(asdict(config))))
