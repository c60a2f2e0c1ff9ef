"""The result of a simulation: :class:`Trajectory`, with CSV export and an exact ``.npz`` round trip."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from .._display import num, summary_html, summary_repr
from .._io import atomic_write_bytes, atomic_write_text
from ..errors import InputError
from ..state import EULER, INPUT_NAMES, INPUT_UNITS, POSITION, STATE_NAMES, STATE_UNITS
from .events import Event, SimStatus

__all__ = ["Trajectory"]

_FORMAT = "tiltquad.Trajectory/1"
_ARRAYS = ("t", "x", "u_cmd", "u", "reference", "z", "saturation_time")


def _readonly(a, dtype=np.float64) -> np.ndarray:
    a = np.array(a, dtype=dtype)  # always a copy
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class Trajectory:
    """A simulated flight, sampled at ``t`` (read-only arrays, SI units).

    Attributes
    ----------
    t : ndarray (N,)
        Sample times, s.
    x : ndarray (N, 12)
        Full state ``p q r φ θ ψ u v w xE yE zE``.
    u_cmd : ndarray (N, 8)
        Command in effect from each sample to the next (as returned by the controller, before
        saturation); the last sample repeats the last command.
    u : ndarray (N, 8)
        Actual actuator values at each sample (the saturated command for ideal actuators).
    reference : ndarray (N, 12)
        ``reference(t).x`` at each sample.
    z : ndarray (N, n_z)
        Controller internal state in effect at each sample (the ``z`` passed to the controller
        call that governs the interval starting there; the last sample after a call at t_final's
        update time is that call's ``z_next``).
    events : tuple of Event
        In time order.
    status : SimStatus
    message : str
        One human-readable line.
    saturation_time : ndarray (8,)
        Time each actuator's command was clipped, s, in input order.
    state_names, input_names, z_names : tuple of str
    units : mapping
        Unit of ``"t"``, of every state name and of every input name.
    settings : mapping
        The run's options (``dt``, ``controller_dt``, ``t_final``, ``integrator``, ``actuators``
        as a dict, ``ground``, ``record_every``, ``rtol``, ``atol``), JSON-compatible.
    """

    t: np.ndarray
    x: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    reference: np.ndarray
    z: np.ndarray
    events: tuple[Event, ...]
    status: SimStatus
    message: str
    saturation_time: np.ndarray
    state_names: tuple[str, ...] = STATE_NAMES
    input_names: tuple[str, ...] = INPUT_NAMES
    z_names: tuple[str, ...] = ()
    units: Mapping[str, str] = field(default_factory=lambda: _default_units())
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = _readonly(self.t)
        n = t.shape[0] if t.ndim == 1 else -1
        if t.ndim != 1:
            raise InputError(f"Trajectory.t must be 1-D, got shape {t.shape}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "z_names", tuple(str(s) for s in self.z_names))
        for name, cols in (("x", 12), ("u_cmd", 8), ("u", 8), ("reference", 12), ("z", len(self.z_names))):
            a = _readonly(getattr(self, name))
            if a.size == 0 and cols == 0:
                a = _readonly(np.zeros((n, 0)))
            if a.shape != (n, cols):
                raise InputError(f"Trajectory.{name} must have shape ({n}, {cols}), got {a.shape}")
            object.__setattr__(self, name, a)
        sat = _readonly(self.saturation_time)
        if sat.shape != (8,):
            raise InputError(f"Trajectory.saturation_time must have shape (8,), got {sat.shape}")
        object.__setattr__(self, "saturation_time", sat)
        object.__setattr__(self, "events", tuple(self.events))
        object.__setattr__(self, "status", SimStatus(self.status))
        object.__setattr__(self, "message", str(self.message))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "input_names", tuple(self.input_names))
        object.__setattr__(self, "units", MappingProxyType(dict(self.units)))
        object.__setattr__(self, "settings", MappingProxyType(dict(self.settings)))

    def _summary(self) -> list[tuple[str, str]]:
        out = [("status", self.status.value), ("samples", str(self.n_samples))]
        if self.n_samples:
            err = np.linalg.norm(self.x[:, POSITION] - self.reference[:, POSITION], axis=1)
            tilt = np.degrees(np.abs(self.x[:, EULER][:, :2]).max())
            out += [("t", f"{num(self.t[0])}..{num(self.t[-1])} s"),
                    ("final position error", f"{num(err[-1])} m"), ("peak position error", f"{num(err.max())} m"),
                    ("max |phi|, |theta|", f"{num(tilt)} deg")]
        saturated = [n for n, s in zip(self.input_names, self.saturation_time) if s > 0]
        out += [("saturated", " ".join(saturated) or "none"), ("events", str(len(self.events)))]
        return out

    __repr__ = summary_repr
    _repr_html_ = summary_html

    # ------------------------------------------------------------------ conveniences
    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.shape[0])

    @property
    def completed(self) -> bool:
        """True if the run reached ``t_final``."""
        return self.status is SimStatus.COMPLETED

    def columns(self) -> list[str]:
        """CSV header: ``t [s]``, the 12 states, the 8 commands (``..._cmd``), the 8 actual
        inputs, and the 12 reference states (``..._ref``), each ``name [unit]``."""
        u = self.units
        cols = [f"t [{u['t']}]"]
        cols += [f"{s} [{u[s]}]" for s in self.state_names]
        cols += [f"{s}_cmd [{u[s]}]" for s in self.input_names]
        cols += [f"{s} [{u[s]}]" for s in self.input_names]
        cols += [f"{s}_ref [{u[s]}]" for s in self.state_names]
        return cols

    def table(self) -> np.ndarray:
        """The CSV body as an array (N, 41), columns as :meth:`columns`."""
        return np.column_stack([self.t, self.x, self.u_cmd, self.u, self.reference])

    def column_names(self) -> list[str]:
        """:meth:`columns` without the units: ``t``, ``p`` … ``zE``, ``Omega1_cmd`` …, ``Omega1`` …,
        ``p_ref`` …."""
        return (["t"] + list(self.state_names) + [f"{s}_cmd" for s in self.input_names] + list(self.input_names)
                + [f"{s}_ref" for s in self.state_names])

    def column_units(self) -> dict[str, str]:
        """``{column: unit}`` for :meth:`column_names` (SI: s, rad/s, rad, m/s, m)."""
        u = self.units
        return {c: u[c.removesuffix("_cmd").removesuffix("_ref")] for c in self.column_names()}

    def to_pandas(self):
        """The CSV's table as a ``pandas.DataFrame`` (N rows, columns :meth:`column_names`), with
        ``df.attrs["units"]`` = :meth:`column_units` and ``df.attrs["status"]``.

        Raises
        ------
        InputError
            If pandas is not installed.
        """
        try:
            import pandas as pd
        except ImportError:
            raise InputError("Trajectory.to_pandas needs pandas: pip install pandas") from None
        df = pd.DataFrame(np.array(self.table()), columns=self.column_names())
        df.attrs["units"] = self.column_units()
        df.attrs["status"] = self.status.value
        return df

    def series(self, name: str) -> tuple[np.ndarray, str]:
        """One column of :meth:`column_names` for display: ``(values (N,), unit)``, angles in degrees.

        Raises
        ------
        InputError
            For an unknown column name.
        """
        names = self.column_names()
        if name not in names:
            raise InputError(f"unknown trajectory column {name!r}; columns: {', '.join(names)}")
        values, unit = self.table()[:, names.index(name)], self.column_units()[name]
        if unit == "rad":
            return np.degrees(values), "deg"
        return values, unit

    def plot(self, names: Sequence[str] = ("xE", "yE", "zE"), *, ax=None, reference: bool = True):
        """Plot columns of :meth:`column_names` against ``t`` (angles in degrees) on one axis.

        Parameters
        ----------
        names : sequence of str
            Columns to draw (default the position ``xE yE zE``).
        ax : matplotlib Axes, optional
            Where to draw; a new figure when omitted.
        reference : bool
            Also draw each state's reference (``<name>_ref``), dashed, when it exists.

        Returns
        -------
        matplotlib.figure.Figure
            The figure of ``ax``.
        """
        if isinstance(names, str):
            names = (names,)
        data = [(n, *self.series(n)) for n in names]  # compute (and validate) before drawing
        if ax is None:
            import matplotlib.pyplot as plt

            _, ax = plt.subplots(figsize=(7, 3.5), layout="constrained")
        for name, values, unit in data:
            (line,) = ax.plot(self.t, values, label=f"{name} [{unit}]")
            if reference and f"{name}_ref" in self.column_names():
                ax.plot(self.t, self.series(f"{name}_ref")[0], "--", color=line.get_color(), lw=1,
                        label=f"{name}_ref")
        ax.set_xlabel("t [s]")
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
        return ax.figure

    # ------------------------------------------------------------------ files
    def save_mat(self, path: str | os.PathLike) -> Path:
        """Write every array, the names, units and status to a MATLAB ``.mat`` file (v5), atomically.

        Variables: ``t`` (N, 1), ``x`` (N, 12), ``u_cmd``, ``u`` (N, 8), ``reference`` (N, 12),
        ``z`` (N, k), ``saturation_time`` (8, 1), ``state_names``, ``input_names``, ``z_names``,
        ``columns`` (:meth:`column_names`), ``units`` (one per column), ``status``, ``message``.
        """
        import scipy.io

        cols = self.column_names()
        units = self.column_units()
        buf = io.BytesIO()
        scipy.io.savemat(buf, {
            **{k: np.asarray(getattr(self, k)) for k in _ARRAYS},
            "state_names": np.array(self.state_names, dtype=object),
            "input_names": np.array(self.input_names, dtype=object),
            "z_names": np.array(self.z_names, dtype=object),
            "columns": np.array(cols, dtype=object), "units": np.array([units[c] for c in cols], dtype=object),
            "status": self.status.value, "message": self.message,
        }, do_compression=True, oned_as="column")
        return atomic_write_bytes(path, buf.getvalue())

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write :meth:`columns` and :meth:`table` as CSV (``%.17g``: floats round-trip), atomically.

        The controller state ``z``, the events and the status are not in the CSV; :meth:`save`
        keeps everything.
        """
        buf = io.StringIO()
        buf.write(",".join(self.columns()) + "\n")
        np.savetxt(buf, self.table(), fmt="%.17g", delimiter=",")
        return atomic_write_text(path, buf.getvalue())

    def save(self, path: str | os.PathLike) -> Path:
        """Write everything to ``path`` (NumPy ``.npz``, no pickles), atomically; exactly that path
        is written (no suffix is added). :meth:`load` reads it back exactly."""
        meta = {
            "format": _FORMAT,
            "events": [e.to_dict() for e in self.events],
            "status": self.status.value,
            "message": self.message,
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "z_names": list(self.z_names),
            "units": dict(self.units),
            "settings": dict(self.settings),
        }
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(meta)), **{k: np.asarray(getattr(self, k)) for k in _ARRAYS})
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectory":
        """Read a file written by :meth:`save`.

        Raises
        ------
        InputError
            If the file cannot be read or is not a saved trajectory.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in _ARRAYS}
                meta = json.loads(str(data["meta"]))
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: not a saved tiltquad trajectory ({exc})") from None
        if meta.get("format") != _FORMAT:
            raise InputError(f"{path}: not a saved tiltquad trajectory (format {meta.get('format')!r})")
        return cls(
            **arrays,
            events=tuple(Event(**e) for e in meta["events"]),
            status=meta["status"], message=meta["message"],
            state_names=tuple(meta["state_names"]), input_names=tuple(meta["input_names"]),
            z_names=tuple(meta["z_names"]), units=meta["units"], settings=meta["settings"],
        )


def _default_units() -> dict[str, str]:
    units = {"t": "s"}
    units.update(zip(STATE_NAMES, STATE_UNITS))
    units.update(zip(INPUT_NAMES, INPUT_UNITS))
    return units
