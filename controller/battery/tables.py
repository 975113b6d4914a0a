"""Look-up tables over SoC (fraction 0..1) × temperature (°C) with bilinear interpolation.

Outside the grid the value is clamped to the edge and the lookup reports ``extrapolating``.
A grid with a single point means "no dependence on that axis" (never extrapolating).
The scalar path (``__call__``, ``lookup``, ``d_dsoc``) uses plain Python floats for the 10 ms
runtime; ``evaluate``/``locate`` are the vectorised numpy path for simulation and fitting.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]


def _grid(values: Sequence[float] | ArrayLike, name: str) -> FloatArray:
    grid = np.array(values, dtype=np.float64)
    if grid.ndim != 1 or grid.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D list of numbers, got shape {grid.shape}")
    if not np.all(np.isfinite(grid)):
        raise ValueError(f"{name} must contain finite numbers only")
    if grid.size > 1 and not np.all(np.diff(grid) > 0.0):
        raise ValueError(f"{name} must be strictly increasing, got {grid.tolist()}")
    grid.setflags(write=False)
    return grid


def _locate(grid: list[float], x: float) -> tuple[int, float, bool]:
    """Segment index i, weight w in [0, 1] between grid[i] and grid[i+1], and clamp flag."""
    n = len(grid)
    if n == 1:
        return 0, 0.0, False
    if x <= grid[0]:
        return 0, 0.0, x < grid[0]
    if x >= grid[-1]:
        return n - 2, 1.0, x > grid[-1]
    i = bisect_right(grid, x) - 1
    return i, (x - grid[i]) / (grid[i + 1] - grid[i]), False


def _locate_array(grid: FloatArray, x: FloatArray) -> tuple[IntArray, FloatArray, BoolArray]:
    """Vectorised ``_locate`` (same segment and weight conventions)."""
    n = grid.size
    if n == 1:
        return (np.zeros(x.shape, dtype=np.intp), np.zeros(x.shape), np.zeros(x.shape, dtype=bool))
    xc = np.clip(x, grid[0], grid[-1])
    idx = np.clip(np.searchsorted(grid, xc, side="right") - 1, 0, n - 2)
    w = (xc - grid[idx]) / (grid[idx + 1] - grid[idx])
    flag = (x < grid[0]) | (x > grid[-1])
    return idx.astype(np.intp), w, flag


def _pad2(values: FloatArray) -> FloatArray:
    """Duplicate a single row/column so every axis has >= 2 nodes (segment i+1 always exists)."""
    if values.shape[0] == 1:
        values = np.vstack([values, values])
    if values.shape[1] == 1:
        values = np.hstack([values, values])
    return values


@dataclass(frozen=True)
class GridWeights:
    """Precomputed interpolation indices/weights for many (SoC, temperature) points on one grid."""

    i_soc: IntArray
    w_soc: FloatArray
    i_temp: IntArray
    w_temp: FloatArray
    extrapolating: BoolArray
    flat_index: IntArray  # i_soc * n_cols + i_temp into the padded value array
    n_cols: int


class Table2D:
    """Value over SoC (fraction) × temperature (°C); ``values`` has shape (n_soc, n_temp)."""

    __slots__ = ("_d", "_slope", "_soc", "_temp", "_v", "soc_grid", "temp_grid_c", "values")

    soc_grid: FloatArray
    temp_grid_c: FloatArray
    values: FloatArray

    def __init__(
        self,
        soc_grid: Sequence[float] | ArrayLike,
        temp_grid_c: Sequence[float] | ArrayLike,
        values: ArrayLike,
    ) -> None:
        soc = _grid(soc_grid, "soc_grid")
        temp = _grid(temp_grid_c, "temp_grid_c")
        vals = np.array(values, dtype=np.float64)
        if vals.ndim == 1 and temp.size == 1:
            vals = vals.reshape(-1, 1)
        if vals.shape != (soc.size, temp.size):
            raise ValueError(
                f"values must have shape (n_soc, n_temp) = ({soc.size}, {temp.size}), "
                f"got {vals.shape}"
            )
        if not np.all(np.isfinite(vals)):
            raise ValueError("values must contain finite numbers only")
        vals.setflags(write=False)
        self.soc_grid = soc
        self.temp_grid_c = temp
        self.values = vals
        padded = _pad2(vals)
        soc_pad = soc if soc.size > 1 else np.array([soc[0], soc[0] + 1.0])
        seg = np.diff(soc_pad)
        self._d = padded
        self._soc: list[float] = [float(x) for x in soc]
        self._temp: list[float] = [float(x) for x in temp]
        self._v: list[list[float]] = padded.tolist()
        slope = np.diff(padded, axis=0) / seg[:, None]
        if soc.size == 1:
            slope = np.zeros_like(slope)
        self._slope: list[list[float]] = slope.tolist()

    # ----------------------------------------------------------------- scalar (runtime) path
    @property
    def soc_min(self) -> float:
        """First SoC node."""
        return self._soc[0]

    @property
    def soc_max(self) -> float:
        """Last SoC node."""
        return self._soc[-1]

    @property
    def grid_key(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Hashable identity of the grids (tables with equal keys can share located weights)."""
        return (tuple(self._soc), tuple(self._temp))

    def locate(self, soc: float, temp_c: float) -> tuple[int, float, int, float, bool]:
        """(i_soc, w_soc, i_temp, w_temp, extrapolating) for one point (plain floats).

        Same conventions as ``_locate`` (inlined here: this is the per-tick hot path).
        """
        flag = False
        g = self._soc
        n = len(g)
        if n == 1:
            i, ws = 0, 0.0
        elif soc <= g[0]:
            i, ws, flag = 0, 0.0, soc < g[0]
        elif soc >= g[-1]:
            i, ws, flag = n - 2, 1.0, soc > g[-1]
        else:
            i = bisect_right(g, soc) - 1
            ws = (soc - g[i]) / (g[i + 1] - g[i])
        g = self._temp
        n = len(g)
        if n == 1:
            j, wt = 0, 0.0
        elif temp_c <= g[0]:
            j, wt, flag = 0, 0.0, flag or temp_c < g[0]
        elif temp_c >= g[-1]:
            j, wt, flag = n - 2, 1.0, flag or temp_c > g[-1]
        else:
            j = bisect_right(g, temp_c) - 1
            wt = (temp_c - g[j]) / (g[j + 1] - g[j])
        return i, ws, j, wt, flag

    def at(self, i: int, ws: float, j: int, wt: float) -> float:
        """Bilinear value at located weights (see ``locate``)."""
        r0 = self._v[i]
        r1 = self._v[i + 1]
        lo = r0[j] + wt * (r0[j + 1] - r0[j])
        hi = r1[j] + wt * (r1[j + 1] - r1[j])
        return lo + ws * (hi - lo)

    def slope_at(self, i: int, j: int, wt: float) -> float:
        """dValue/dSoC of segment i at located temperature weight."""
        s = self._slope[i]
        return s[j] + wt * (s[j + 1] - s[j])

    def value_slope(self, soc: float, temp_c: float) -> tuple[float, float, bool]:
        """(value, d_dsoc, extrapolating) in one call (``at`` and ``slope_at`` inlined)."""
        i, ws, j, wt, flag = self.locate(soc, temp_c)
        r0 = self._v[i]
        r1 = self._v[i + 1]
        lo = r0[j] + wt * (r0[j + 1] - r0[j])
        hi = r1[j] + wt * (r1[j + 1] - r1[j])
        sl = self._slope[i]
        return lo + ws * (hi - lo), sl[j] + wt * (sl[j + 1] - sl[j]), flag

    def __call__(self, soc: float, temp_c: float) -> float:
        """Bilinear value, clamped at the grid edges."""
        return self.value_slope(soc, temp_c)[0]

    def lookup(self, soc: float, temp_c: float) -> tuple[float, bool]:
        """(value, extrapolating): extrapolating is True when the point was clamped."""
        value, _, flag = self.value_slope(soc, temp_c)
        return value, flag

    def d_dsoc(self, soc: float, temp_c: float) -> float:
        """Slope along SoC [value per unit SoC fraction] of the segment containing ``soc``.

        At or beyond the grid edges the edge segment's slope is returned (not 0), so an EKF
        using it as Jacobian keeps observability when the estimate sits on a table edge. At an
        interior node the segment to the right is used. A single-point SoC grid gives 0.
        """
        return self.value_slope(soc, temp_c)[1]

    # ----------------------------------------------------------------- vectorised path
    def weights(self, soc: ArrayLike, temp_c: ArrayLike) -> GridWeights:
        """Locate many points once; reuse with ``evaluate_at`` for tables on the same grids."""
        s, t = np.broadcast_arrays(np.asarray(soc, np.float64), np.asarray(temp_c, np.float64))
        i, ws, fs = _locate_array(self.soc_grid, s)
        j, wt, ft = _locate_array(self.temp_grid_c, t)
        n_cols = self._d.shape[1]
        return GridWeights(i, ws, j, wt, fs | ft, i * n_cols + j, n_cols)

    def evaluate_at(self, w: GridWeights) -> FloatArray:
        """Bilinear values at precomputed weights (same formula as the scalar path)."""
        n_cols = self._d.shape[1]
        if w.n_cols != n_cols:
            raise ValueError("GridWeights were located on a table with different grids")
        flat = self._d.ravel()
        k = w.flat_index
        wt = w.w_temp
        a = flat.take(k)
        lo = a + wt * (flat.take(k + 1) - a)
        b = flat.take(k + n_cols)
        hi = b + wt * (flat.take(k + (n_cols + 1)) - b)
        out: FloatArray = lo + w.w_soc * (hi - lo)
        return out

    def evaluate(self, soc: ArrayLike, temp_c: ArrayLike) -> FloatArray:
        """Vectorised bilinear values (clamped), arrays broadcast together."""
        return self.evaluate_at(self.weights(soc, temp_c))

    def extrapolating(self, soc: ArrayLike, temp_c: ArrayLike) -> BoolArray:
        """Vectorised clamp flags."""
        return self.weights(soc, temp_c).extrapolating

    # ----------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: grids and values (rows per SoC node)."""
        return {
            "soc_grid": self.soc_grid.tolist(),
            "temp_grid_c": self.temp_grid_c.tolist(),
            "values": self.values.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Table2D:
        """Inverse of ``to_dict``; ValueError (one line) on a malformed dict."""
        _check_keys(data, ("soc_grid", "temp_grid_c", "values"))
        return cls(
            _numbers(data["soc_grid"], "soc_grid", 1),
            _numbers(data["temp_grid_c"], "temp_grid_c", 1),
            _numbers(data["values"], "values", 2),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Table2D):
            return NotImplemented
        return (
            np.array_equal(self.soc_grid, other.soc_grid)
            and np.array_equal(self.temp_grid_c, other.temp_grid_c)
            and np.array_equal(self.values, other.values)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Table2D(n_soc={self.soc_grid.size}, n_temp={self.temp_grid_c.size})"


def _one_grid(tables: Sequence[Table2D]) -> bool:
    return len({t.grid_key for t in tables}) == 1


def stack_if_shared(tables: Sequence[Table2D]) -> TableStack | None:
    """A :class:`TableStack` of ``tables`` when they share one grid, else None (each table is
    then looked up on its own)."""
    return TableStack(tables) if _one_grid(tables) else None


class TableStack:
    """Several Table2D on identical grids evaluated with one locate (runtime hot path)."""

    __slots__ = ("_first", "_m", "_v", "tables")

    def __init__(self, tables: Sequence[Table2D]) -> None:
        if not tables or not _one_grid(tables):
            raise ValueError("TableStack needs at least one table and identical grids")
        self.tables = tuple(tables)
        first = self._first = self.tables[0]
        self._m = len(self.tables)
        rows, cols = first._d.shape
        # node (i, j) -> tuple of the m table values
        self._v: list[list[tuple[float, ...]]] = [
            [tuple(t._v[i][j] for t in self.tables) for j in range(cols)] for i in range(rows)
        ]

    def lookup(self, soc: float, temp_c: float) -> tuple[list[float], bool]:
        """([value of each table], extrapolating) — bilinear, clamped."""
        i, ws, j, wt, flag = self._first.locate(soc, temp_c)  # every table has these grids
        row0 = self._v[i]
        row1 = self._v[i + 1]
        a, b, c, d = row0[j], row0[j + 1], row1[j], row1[j + 1]
        out = []
        for k in range(self._m):
            lo = a[k] + wt * (b[k] - a[k])
            hi = c[k] + wt * (d[k] - c[k])
            out.append(lo + ws * (hi - lo))
        return out, flag


class Table1D:
    """Value over temperature (°C), e.g. capacity; one point means temperature-independent."""

    __slots__ = ("_d", "_temp", "_v", "temp_grid_c", "values")

    temp_grid_c: FloatArray
    values: FloatArray

    def __init__(self, temp_grid_c: Sequence[float] | ArrayLike, values: ArrayLike) -> None:
        temp = _grid(temp_grid_c, "temp_grid_c")
        vals = np.array(values, dtype=np.float64)
        if vals.shape != (temp.size,):
            raise ValueError(f"values must have shape ({temp.size},), got {vals.shape}")
        if not np.all(np.isfinite(vals)):
            raise ValueError("values must contain finite numbers only")
        vals.setflags(write=False)
        self.temp_grid_c = temp
        self.values = vals
        self._d = vals if vals.size > 1 else np.array([vals[0], vals[0]])
        self._temp: list[float] = [float(x) for x in temp]
        self._v: list[float] = [float(x) for x in self._d]

    def __call__(self, temp_c: float) -> float:
        """Linear value, clamped at the grid edges."""
        j, wt, _ = _locate(self._temp, temp_c)
        v = self._v
        return v[j] + wt * (v[j + 1] - v[j])

    def lookup(self, temp_c: float) -> tuple[float, bool]:
        """(value, extrapolating)."""
        j, wt, flag = _locate(self._temp, temp_c)
        v = self._v
        return v[j] + wt * (v[j + 1] - v[j]), flag

    def evaluate(self, temp_c: ArrayLike) -> FloatArray:
        """Vectorised linear values (clamped)."""
        return self.evaluate_with_flag(temp_c)[0]

    def evaluate_with_flag(self, temp_c: ArrayLike) -> tuple[FloatArray, BoolArray]:
        """Vectorised (values, extrapolating)."""
        t = np.asarray(temp_c, np.float64)
        j, wt, flag = _locate_array(self.temp_grid_c, t)
        d = self._d
        out: FloatArray = d[j] + wt * (d[j + 1] - d[j])
        return out, flag

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"temp_grid_c": self.temp_grid_c.tolist(), "values": self.values.tolist()}

    @classmethod
    def from_dict(cls, data: Any) -> Table1D:
        """Inverse of ``to_dict``; ValueError (one line) on a malformed dict."""
        _check_keys(data, ("temp_grid_c", "values"))
        return cls(
            _numbers(data["temp_grid_c"], "temp_grid_c", 1),
            _numbers(data["values"], "values", 1),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Table1D):
            return NotImplemented
        return np.array_equal(self.temp_grid_c, other.temp_grid_c) and np.array_equal(
            self.values, other.values
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Table1D(n_temp={self.temp_grid_c.size})"


def _check_keys(data: Any, keys: tuple[str, ...]) -> None:
    if not isinstance(data, dict):
        raise ValueError(f"expected an object with keys {list(keys)}, got {type(data).__name__}")
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"missing key '{missing[0]}' (expected keys {list(keys)})")
    extra = sorted(set(data) - set(keys))
    if extra:
        raise ValueError(f"unknown key '{extra[0]}' (expected keys {list(keys)})")


def _numbers(data: Any, name: str, ndim: int) -> list[Any]:
    """Check a (nested) JSON list of real numbers of the given depth; return it unchanged."""

    def bad(x: Any) -> bool:
        return isinstance(x, bool) or not isinstance(x, int | float)

    if not isinstance(data, list):
        raise ValueError(f"'{name}' must be a list, got {type(data).__name__}")
    if ndim == 1:
        for k, x in enumerate(data):
            if bad(x):
                raise ValueError(f"'{name}[{k}]' must be a number, got {x!r}")
        return data
    for r, row in enumerate(data):
        if not isinstance(row, list):
            raise ValueError(f"'{name}[{r}]' must be a list, got {type(row).__name__}")
        if len(row) != len(data[0]):
            raise ValueError(
                f"'{name}' rows must have equal length: row {r} has {len(row)}, "
                f"row 0 has {len(data[0])}"
            )
        for k, x in enumerate(row):
            if bad(x):
                raise ValueError(f"'{name}[{r}][{k}]' must be a number, got {x!r}")
    return data
