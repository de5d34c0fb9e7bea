"""The plugin boundary: what a plugin hands the harness is checked once per call, and every plugin call is bounded
in time.

Contracts (:mod:`topobench.harness.specs`), each violation a :class:`PluginContractError` of one line naming the
plugin and what was wrong (the run fails with it: exit 1, like any failed run):

- a descriptor's ``describe`` returns an ``(N, dim)`` floating array for N images, finite, no all-zero row, rows of
  unit L2 norm (the ``Descriptor`` contract; a descriptor that documents other rows sets ``unit_norm = False``),
  and ``dim`` does not change between calls (nor between the map's and the query's descriptors);
- an FF3D model's ``infer`` returns ``(N, 4, 4)`` poses for N views, each view either all NaN (not registered, the
  models' convention) or finite with an orthonormal rotation of determinant +1 and last row ``[0, 0, 0, 1]``;
- a method's ``localize`` yields one estimate per query frame it was given, each frame once, with a finite
  ``(3,)`` pose.

Time (``timeout.descriptor``, ``timeout.ff3d``, ``timeout.method`` in seconds, 0 = no limit): a ``describe`` call
(one batch), an ``infer`` call and a method's step to its next estimate that run past their limit raise
:class:`PluginTimeout` in the process that runs them (``SIGALRM`` through ``setitimer``, re-sent every second
until the call gives up, so a plugin that swallows one alarm gets the next; a call that swallows them all and
returns late fails all the same). The worker process then ends
normally and reports the failure, which counts for ``--retries`` like a crash; no process is left behind. A
call stuck in native code that never returns to Python is beyond this (the alarm is handled when it does).

The checks cost microseconds per call (a few vectorised reductions over the returned rows; a set lookup per
estimate) against milliseconds to seconds for the calls themselves.
"""

from __future__ import annotations

import math
import signal
import threading
import time
import weakref
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np

from topobench.harness.specs import FF3DModel, FF3DOutput

__all__ = ["PluginContractError", "PluginTimeout", "DEFAULT_TIMEOUTS", "configure", "deadline", "check_descriptors",
           "check_descriptor_dims", "described", "code_fingerprint", "code_parts", "CheckedFF3D", "checked_ff3d",
           "check_ff3d_output", "checked_estimates"]

#: seconds per call of each plugin kind (a descriptor batch, an FF3D call, a method's step to its next estimate)
DEFAULT_TIMEOUTS: dict[str, float] = {"descriptor": 600.0, "ff3d": 600.0, "method": 600.0}
_timeouts: dict[str, float] = dict(DEFAULT_TIMEOUTS)
_NORM_TOL = 1e-3


class PluginContractError(RuntimeError):
    """A plugin handed the harness something its contract rules out (one line: the plugin and what was wrong)."""


class PluginTimeout(RuntimeError):
    """A plugin call ran past its ``timeout.<kind>``; a failure that counts for ``--retries``."""


class _Alarm(BaseException):
    """Raised by the alarm inside the plugin's code (a BaseException: ``except Exception`` does not swallow it)."""


def configure(timeouts: Mapping[str, Any] | None) -> None:
    """Set this process's per-call limits from the resolved ``timeout`` section (missing kinds keep the default)."""
    _timeouts.clear()
    _timeouts.update(DEFAULT_TIMEOUTS)
    for kind, seconds in (timeouts or {}).items():
        _timeouts[kind] = float(seconds)


#: the calls in progress, innermost last: (absolute deadline, kind, plugin, call)
_stack: list[tuple[float, str, str, str]] = []


def _arm() -> None:
    live = [d for d in _stack if math.isfinite(d[0])]
    if not live:
        signal.setitimer(signal.ITIMER_REAL, 0)
        return
    left = min(d[0] for d in live) - time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, max(left, 1e-3), 1.0)


def _on_alarm(signum: int, frame: Any) -> None:
    if any(d[0] <= time.monotonic() + 1e-3 for d in _stack):
        raise _Alarm()


@contextmanager
def deadline(kind: str, plugin: str, call: str) -> Iterator[None]:
    """Bound one plugin call by ``timeout.<kind>``: past it, :class:`PluginTimeout` naming the plugin and the call.
    Only the main thread can take the alarm; elsewhere (and with a limit of 0) the call is unbounded."""
    seconds = _timeouts.get(kind, 0.0)
    if seconds <= 0 or threading.current_thread() is not threading.main_thread():
        yield
        return
    if not _stack:
        signal.signal(signal.SIGALRM, _on_alarm)
    end = time.monotonic() + seconds
    _stack.append((end, kind, plugin, call))
    _arm()

    def timed_out() -> PluginTimeout:   # built only when it happens: this guards every estimate of a run
        return PluginTimeout(f"{kind} {plugin!r}: {call} ran past its timeout of {seconds:g} s (timeout.{kind}; "
                             f"--set timeout.{kind}=SECONDS, 0 for none)")

    try:
        yield
        if time.monotonic() > end:   # it swallowed the alarms and returned late: still past its timeout
            raise timed_out()
    except _Alarm:
        raise timed_out() from None
    finally:   # the alarm blocked meanwhile: one that fires now must not escape from here
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        _stack.pop()
        _arm()
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGALRM})


def code_fingerprint(plugin: Any) -> dict[str, Any]:
    """What the caches key a plugin on: its ``fingerprint``, and for a third-party plugin also the code it runs
    (:meth:`~topobench.harness.host.registry.Entry.code_identity`: distribution, version, and for an editable or
    unversioned install its source's sha256), so an edited plugin is not served its old outputs. A built-in's is
    its fingerprint unchanged (editing topobench does not invalidate every cache)."""
    fp = plugin.fingerprint
    code = getattr(plugin, "_topobench_plugin", None)
    return fp if code is None else {**dict(fp), "plugin_code": code}


def code_parts(plugin: Any) -> list[dict[str, Any]]:
    """A third-party plugin's code identity as extra key parts (``[]`` for a built-in: its keys stay as they were)."""
    code = getattr(plugin, "_topobench_plugin", None)
    return [] if code is None else [code]


def _name(obj: Any) -> str:
    return str(getattr(obj, "name", type(obj).__name__))


# ---------------------------------------------------------------------------------------------- descriptors
def check_descriptors(descriptor: Any, n_images: int, out: Any) -> np.ndarray:
    """``out`` of ``descriptor.describe`` on ``n_images`` images, checked against the ``Descriptor`` contract;
    returns it as an array."""
    name = _name(descriptor)
    arr = np.asarray(out) if out is not None else np.zeros((0,))
    dim = getattr(descriptor, "dim", None)

    def bad(what: str) -> PluginContractError:
        return PluginContractError(f"descriptor {name!r}: describe() on {n_images} image(s) {what}")

    if arr.ndim != 2 or arr.shape[0] != n_images or (dim is not None and arr.shape[1] != dim):
        raise bad(f"returned shape {tuple(arr.shape)}, expected ({n_images}, {dim})")
    problem = _rows_problem(arr, getattr(descriptor, "unit_norm", True))
    if problem:
        raise bad("returned " + problem)
    try:   # per object, weakly: a new descriptor that happens to reuse a dead one's id is not compared with it
        seen = _dims.setdefault(descriptor, arr.shape[1])
    except TypeError:   # not weak-referenceable (__slots__): the run's map-versus-query check still holds
        seen = arr.shape[1]
    if seen != arr.shape[1]:
        raise bad(f"returned dimension {arr.shape[1]}, an earlier call {seen}: the dimension changed between calls")
    return arr


_dims: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()


def described(descriptor: Any, images: list[Any]) -> np.ndarray:
    """``descriptor.describe(images)`` bounded by ``timeout.descriptor`` and checked (:func:`check_descriptors`)."""
    with deadline("descriptor", _name(descriptor), "describe()"):
        out = descriptor.describe(images)
    return check_descriptors(descriptor, len(images), out)


def _rows_problem(arr: np.ndarray, unit_norm: bool) -> str | None:
    """What is wrong with descriptor rows ``arr`` (2-D), or None: dtype, non-finite, all-zero, not unit-norm."""
    if not np.issubdtype(arr.dtype, np.floating):
        return f"dtype {arr.dtype}, expected float32"
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        return f"non-finite values (NaN or inf) in {int((~finite).sum())} row(s)"
    norms = np.sqrt(np.einsum("ij,ij->i", arr, arr, dtype=np.float64))
    if (norms == 0).any():
        return f"{int((norms == 0).sum())} all-zero row(s)"
    if unit_norm and (np.abs(norms - 1.0) > _NORM_TOL).any():
        worst = float(norms[np.argmax(np.abs(norms - 1.0))])
        return (f"rows that are not unit-norm (an L2 norm of {worst:.4g}; the contract is L2-normalised rows, or "
                "unit_norm = False)")
    return None


def check_descriptor_dims(descriptor: Any, map_desc: np.ndarray, q_desc: np.ndarray | None) -> None:
    """The map's and the query's descriptors of one run, cached ones included (a cache written before these checks,
    or by another process), have the descriptor's one ``dim`` and valid rows: a few ms once per run."""
    for what, arr in (("map", map_desc), ("query", q_desc)):
        problem = None if arr is None else _rows_problem(arr, getattr(descriptor, "unit_norm", True))
        if problem:
            raise PluginContractError(f"descriptor {_name(descriptor)!r}: the {what} descriptors have {problem}")
    dims = {int(map_desc.shape[1])} | ({int(q_desc.shape[1])} if q_desc is not None else set())
    dim = getattr(descriptor, "dim", None)
    if len(dims) > 1 or (dim is not None and dims != {dim}):
        raise PluginContractError(f"descriptor {_name(descriptor)!r}: the dimension changed between calls (map "
                                  f"{map_desc.shape[1]}, query {None if q_desc is None else q_desc.shape[1]}, "
                                  f"dim {dim})")


# ----------------------------------------------------------------------------------------------------- FF3D
def check_ff3d_output(name: str, n_views: int, out: Any) -> FF3DOutput:
    """``out`` of an FF3D model's ``infer`` on ``n_views`` images checked against the ``FF3DModel`` contract."""
    poses, conf = (out.poses, out.confidence) if isinstance(out, FF3DOutput) else (out, None)
    T = np.asarray(poses) if poses is not None else np.zeros((0,))

    def bad(what: str) -> PluginContractError:
        return PluginContractError(f"ff3d {name!r}: infer() on {n_views} view(s) {what}")

    if T.shape != (n_views, 4, 4):
        raise bad(f"returned poses of shape {tuple(T.shape)}, expected ({n_views}, 4, 4)")
    if not np.issubdtype(T.dtype, np.floating):
        raise bad(f"returned poses of dtype {T.dtype}, expected float64")
    flat = T.reshape(n_views, 16)
    nan_rows = np.isnan(flat).all(axis=1)            # a view it did not register: all NaN, the models' convention
    finite = np.isfinite(flat).all(axis=1)
    if not (nan_rows | finite).all():
        raise bad(f"returned non-finite poses (inf, or NaN mixed with numbers) for view(s) "
                  f"{np.flatnonzero(~(nan_rows | finite)).tolist()[:5]}")
    R = T[finite, :3, :3].astype(np.float64)
    err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(R) else np.zeros(0)
    det = np.linalg.det(R) if len(R) else np.zeros(0)
    wrong = (err > 1e-3) | (np.abs(det - 1.0) > 1e-3)
    if wrong.any():
        views = np.flatnonzero(finite)[wrong].tolist()
        raise bad(f"returned rotations that are not orthonormal with det +1 for {len(views)} view(s) {views[:5]} "
                  f"(|RRᵀ − I| up to {float(err.max()):.3g})")
    if len(R) and np.abs(T[finite, 3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        raise bad("returned poses whose last row is not [0, 0, 0, 1]")
    if conf is not None and np.asarray(conf).shape not in ((n_views,), ()):
        raise bad(f"returned confidence of shape {np.asarray(conf).shape}, expected ({n_views},)")
    return out if isinstance(out, FF3DOutput) else FF3DOutput(np.asarray(T, np.float64))


class CheckedFF3D(FF3DModel):
    """An FF3D model whose every ``infer`` is bounded by ``timeout.ff3d`` and checked (:func:`check_ff3d_output`);
    every other attribute is the model's own."""

    def __init__(self, model: FF3DModel, label: str | None = None) -> None:
        self.model = model
        self.label = label or _name(model)
        self.name = model.name
        self.input_size = model.input_size

    def __getattr__(self, attr: str) -> Any:
        if attr == "model":
            raise AttributeError(attr)
        return getattr(self.model, attr)

    @property
    def fingerprint(self) -> dict[str, Any]:
        return code_fingerprint(self.model)

    def infer(self, images, intrinsics=None) -> FF3DOutput:
        with deadline("ff3d", self.label, "infer()"):
            out = self.model.infer(images, intrinsics)
        return check_ff3d_output(self.label, len(images), out)


def checked_ff3d(model: FF3DModel | None, label: str | None) -> FF3DModel | None:
    """``model`` wrapped in :class:`CheckedFF3D` (None stays None; an already wrapped model is not wrapped again)."""
    return model if model is None or isinstance(model, CheckedFF3D) else CheckedFF3D(model, label)


# --------------------------------------------------------------------------------------------------- methods
def checked_estimates(estimates: Iterable[Any], method: str, indices: Iterable[int]) -> Iterator[Any]:
    """The estimates a method yields, each bounded by ``timeout.method`` and checked: a query frame it was given
    (``indices``), each once, a finite ``(3,)`` pose; at the end, one estimate for every frame."""
    expected = list(indices)
    todo = set(expected)
    it = iter(estimates)
    k = 0
    while True:
        with deadline("method", method, f"localize() step {k}"):
            est = next(it, None)
        if est is None:
            break
        index = getattr(est, "index", None)
        if index not in todo:
            what = "a second time" if index in expected else "which is not a query frame it was given"
            raise PluginContractError(f"method {method!r}: localize() yielded an estimate for frame {index!r} {what}")
        pose = np.asarray(getattr(est, "pose", None))
        if pose.shape != (3,) or not np.issubdtype(pose.dtype, np.number) or not np.isfinite(pose).all():
            raise PluginContractError(f"method {method!r}: localize() yielded a pose {pose.tolist()!r} for frame "
                                      f"{index}; expected a finite (x, y, yaw)")
        todo.discard(index)
        k += 1
        yield est
    if todo:
        raise PluginContractError(f"method {method!r}: localize() yielded {k} estimate(s) for {len(expected)} query "
                                  f"frames (missing e.g. frame {min(todo)}); a method yields one per frame")
