"""Straight-line programs traced from :mod:`flexopt.model.recursive` (for Pyomo, and for checks).

The recursive model is plain Python over arrays.  Run on :class:`Value`
objects instead of floats, it records every ``+ - * /``, ``sin`` and ``cos``
on a :class:`Tape`: a DAG in which equal operations are stored once
(hash-consing, so common subexpressions are shared) and operations on
known constants are folded (``0 * x = 0``, ``x + 0 = x``, ``2 * 3 = 6``: the
structural zeros of the link-by-link Jacobians disappear).  The structure
entries of the parameter vector (number of links, modes, offsets, gravity on
or off) are always concrete, so loops and branches unroll while tracing.

:class:`Program` is the live part of a tape for chosen outputs, in
evaluation order.  ``program.run(inputs, sin, cos)`` replays it on any
objects that support the arithmetic (Pyomo variables and expressions, the
collocation planner's tracing nodes, floats); ``program.source(name)`` prints
it as a Python function.
"""

from __future__ import annotations

import math
import threading
import types
from typing import Any

import numpy as np

from . import recursive

__all__ = ["Tape", "Value", "Program", "trace_arm", "traced", "ArmPrograms"]

_CURRENT = threading.local()

_ADD, _SUB, _MUL, _DIV, _NEG, _SIN, _COS, _IN = range(8)
_SYMBOL = {_ADD: "+", _SUB: "-", _MUL: "*", _DIV: "/"}


class Value:
    """A traced scalar: one node of the current :class:`Tape`."""

    __slots__ = ("idx",)

    def __init__(self, idx: int):
        self.idx = idx

    def _tape(self) -> "Tape":
        return _CURRENT.tape

    def __add__(self, o):
        return self._tape().binary(_ADD, self, o)

    def __radd__(self, o):
        return self._tape().binary(_ADD, o, self)

    def __sub__(self, o):
        return self._tape().binary(_SUB, self, o)

    def __rsub__(self, o):
        return self._tape().binary(_SUB, o, self)

    def __mul__(self, o):
        return self._tape().binary(_MUL, self, o)

    def __rmul__(self, o):
        return self._tape().binary(_MUL, o, self)

    def __truediv__(self, o):
        return self._tape().binary(_DIV, self, o)

    def __rtruediv__(self, o):
        return self._tape().binary(_DIV, o, self)

    def __neg__(self):
        return self._tape().unary(_NEG, self)

    def __pos__(self):
        return self

    def __bool__(self):
        raise TypeError("a traced value has no truth value: branch on structure data only")


def _key(x):
    return ("v", x.idx) if type(x) is Value else ("c", float(x))


class Tape:
    """Records operations on :class:`Value` objects, sharing equal ones and folding constants."""

    def __init__(self):
        self.ops: list[tuple] = []        # (op, a, b) with a, b: Value index or float
        self.names: list[str | None] = []
        self._memo: dict[tuple, Value] = {}

    def __enter__(self):
        self._saved = getattr(_CURRENT, "tape", None)
        _CURRENT.tape = self
        return self

    def __exit__(self, *exc):
        _CURRENT.tape = self._saved
        return False

    def input(self, name: str) -> Value:
        """A named input (e.g. ``q[3]``)."""
        v = Value(len(self.ops))
        self.ops.append((_IN, name, None))
        self.names.append(name)
        return v

    def _node(self, op, a, b=None):
        key = (op, _key(a), None if b is None else _key(b))
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        v = Value(len(self.ops))
        self.ops.append((op, a.idx if type(a) is Value else float(a),
                         None if b is None else (b.idx if type(b) is Value else float(b))))
        self.names.append(None)
        self._memo[key] = v
        return v

    def binary(self, op, a, b):
        """``a op b`` (op: add, sub, mul, div) for Values or floats: folded, shared, or a new node."""
        ca, cb = type(a) is not Value, type(b) is not Value
        if ca and cb:
            a, b = float(a), float(b)
            return a + b if op == _ADD else a - b if op == _SUB else a * b if op == _MUL else a / b
        if op == _ADD:
            if ca and a == 0.0:
                return b
            if cb and b == 0.0:
                return a
            if _key(b) < _key(a):  # commutative: one order
                a, b = b, a
        elif op == _SUB:
            if cb and b == 0.0:
                return a
            if ca and a == 0.0:
                return self.unary(_NEG, b)
            if not ca and not cb and a.idx == b.idx:
                return 0.0
        elif op == _MUL:
            if (ca and a == 0.0) or (cb and b == 0.0):
                return 0.0
            if ca and a == 1.0:
                return b
            if cb and b == 1.0:
                return a
            if ca and a == -1.0:
                return self.unary(_NEG, b)
            if cb and b == -1.0:
                return self.unary(_NEG, a)
            if _key(b) < _key(a):
                a, b = b, a
        elif op == _DIV:
            if cb and b == 1.0:
                return a
            if ca and a == 0.0:
                return 0.0
        return self._node(op, a, b)

    def unary(self, op, a):
        """``-a``, ``sin a`` or ``cos a`` for a Value or a float: folded, shared, or a new node."""
        if type(a) is not Value:
            a = float(a)
            return -a if op == _NEG else math.sin(a) if op == _SIN else math.cos(a)
        if op == _NEG and self.ops[a.idx][0] == _NEG:
            return Value(self.ops[a.idx][1])
        return self._node(op, a)

    def program(self, outputs) -> "Program":
        """The live operations for ``outputs`` (a flat list of Values or floats), in evaluation order."""
        live = set()
        stack = [o.idx for o in outputs if type(o) is Value]
        while stack:
            k = stack.pop()
            if k in live:
                continue
            live.add(k)
            op, a, b = self.ops[k]
            if op == _IN:
                continue
            if isinstance(a, int):
                stack.append(a)
            if isinstance(b, int):
                stack.append(b)
        order = sorted(live)
        return Program(self, order, [o.idx if type(o) is Value else float(o) for o in outputs])


def _tsin(x):
    return _CURRENT.tape.unary(_SIN, x) if type(x) is Value else math.sin(x)


def _tcos(x):
    return _CURRENT.tape.unary(_COS, x) if type(x) is Value else math.cos(x)


def _ozeros(shape):
    a = np.empty(shape, dtype=object)
    a.fill(0.0)
    return a


def traced(fn):
    """``fn`` (a function of :mod:`flexopt.model.recursive`) with the tracer's sin, cos and zeros."""
    g = dict(fn.__globals__)
    g.update(sin=_tsin, cos=_tcos, zeros=_ozeros)
    return types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)


class Program:
    """Live operations of a tape for a list of outputs (see the module docstring)."""

    def __init__(self, tape: Tape, order: list[int], outputs: list):
        self.tape = tape
        self.order = order
        self.outputs = outputs
        self.inputs = [k for k in order if tape.ops[k][0] == _IN]

    def __len__(self) -> int:
        """Number of operations (inputs excluded)."""
        return len(self.order) - len(self.inputs)

    def run(self, inputs: dict, sin, cos) -> list:
        """Evaluate on arbitrary objects: ``inputs`` maps input names to values."""
        ops = self.tape.ops
        names = self.tape.names
        val: dict[int, Any] = {}  # floats, or the Pyomo / sympy expressions the replay builds
        for k in self.order:
            op, a, b = ops[k]
            if op == _IN:
                val[k] = inputs[names[k]]
                continue
            x = val[a] if isinstance(a, int) else a
            if op == _NEG:
                val[k] = -x
            elif op == _SIN:
                val[k] = sin(x)
            elif op == _COS:
                val[k] = cos(x)
            else:
                y = val[b] if isinstance(b, int) else b
                if op == _ADD:
                    val[k] = x + y
                elif op == _SUB:
                    val[k] = x - y
                elif op == _MUL:
                    val[k] = x * y
                else:
                    val[k] = x / y
        return [val[o] if isinstance(o, int) else o for o in self.outputs]

    def source(self, name: str, args: str, targets: list[str], ret: str | None = None) -> str:
        """Python source of a function ``name(args)`` assigning the outputs to ``targets``."""
        ops = self.tape.ops
        names = self.tape.names

        def ref(x):
            return names[x] if isinstance(x, int) and ops[x][0] == _IN else f"t{x}" if isinstance(x, int) else repr(x)

        lines = [f"def {name}({args}):"]
        for k in self.order:
            op, a, b = ops[k]
            if op == _IN:
                continue
            if op == _NEG:
                rhs = f"-{ref(a)}"
            elif op == _SIN:
                rhs = f"sin({ref(a)})"
            elif op == _COS:
                rhs = f"cos({ref(a)})"
            else:
                rhs = f"{ref(a)} {_SYMBOL[op]} {ref(b)}"
            lines.append(f"    t{k} = {rhs}")
        for tgt, o in zip(targets, self.outputs):
            lines.append(f"    {tgt} = {ref(o)}")
        lines.append(f"    return {ret}" if ret else "    return 0")
        return "\n".join(lines) + "\n"


class ArmPrograms:
    """Traced M(q) and h(q, q') of one arm: ``both`` (M upper triangle, then h) and ``elastic``
    (rows n: of M, then h[n:]); see :func:`trace_arm`."""

    def __init__(self, n: int, N: int, both: Program, elastic: Program, symbolic_params: bool):
        self.n, self.N = n, N
        self.both, self.elastic = both, elastic
        self.symbolic_params = symbolic_params

    @property
    def size(self) -> int:
        """Operations in the two programs."""
        return len(self.both) + len(self.elastic)

    def inputs(self, q, qd, p=None) -> dict:
        """The input map of :meth:`Program.run` for coordinate, velocity (and parameter) values."""
        d = {f"q[{i}]": q[i] for i in range(self.N)}
        d.update({f"qd[{i}]": qd[i] for i in range(self.N)})
        if self.symbolic_params:
            d.update({f"p[{k}]": p[k] for k in range(len(p))})
        return d

    def mass_and_bias(self, q, qd, sin, cos, p=None):
        """M (N, N) and h (N,) as object arrays of whatever the replay builds."""
        N = self.N
        vals = self.both.run(self.inputs(q, qd, p), sin, cos)
        M = np.empty((N, N), dtype=object)
        k = 0
        for i in range(N):
            for j in range(i, N):
                M[i, j] = M[j, i] = vals[k]
                k += 1
        h = np.empty(N, dtype=object)
        h[:] = vals[k:]
        return M, h

    def elastic_rows(self, q, qd, sin, cos, p=None):
        """Rows n: of M ((ne, N)) and of h ((ne,)) as object arrays."""
        n, N = self.n, self.N
        vals = self.elastic.run(self.inputs(q, qd, p), sin, cos)
        M_e = np.empty((N - n, N), dtype=object)
        M_e.ravel()[:] = vals[:(N - n) * N]
        h_e = np.empty(N - n, dtype=object)
        h_e[:] = vals[(N - n) * N:]
        return M_e, h_e

    def module_source(self, header: str) -> str:
        """Python source of ``terms_both`` and ``terms_elastic`` (the compiled-kernel signatures of
        :mod:`flexopt.model.terms`), for numba: ``header`` goes first (imports, decorator name ``njit``)."""
        n, N = self.n, self.N
        both_t = [f"M[{i}, {j}]" for i in range(N) for j in range(i, N)] + [f"h[{i}]" for i in range(N)]
        el_t = [f"M[{i}, {j}]" for i in range(n, N) for j in range(N)] + [f"h[{i}]" for i in range(n, N)]
        mirror = "".join(f"    M[{j}, {i}] = M[{i}, {j}]\n" for i in range(N) for j in range(i + 1, N))
        both = self.both.source("terms_both", "q, qd, p, M, h, w", both_t)
        both = both.replace("    return 0\n", mirror + "    return 0\n")
        el = self.elastic.source("terms_elastic", "q, qd, p, M, h, w", el_t)
        return header + "\n\n@njit\n" + both + "\n\n@njit\n" + el


def trace_arm(p, symbolic_params: bool = False) -> ArmPrograms:
    """Trace :func:`~flexopt.model.recursive.arm_terms` for the arm of the parameter vector ``p``.

    Inputs are named ``q[i]``, ``qd[i]`` (and ``p[k]`` for the non-structure
    entries with ``symbolic_params``; otherwise the numeric values of ``p`` are
    folded in).
    """
    p = np.asarray(p, dtype=float)
    n = int(p[0])
    N = n + int(sum(p[2:2 + n]))
    header = 2 + 2 * n
    with Tape() as tape:
        q = [tape.input(f"q[{i}]") for i in range(N)]
        qd = [tape.input(f"qd[{i}]") for i in range(N)]
        if symbolic_params:
            pv = [float(p[k]) if k < header else tape.input(f"p[{k}]") for k in range(p.size)]
        else:
            pv = [float(v) for v in p]
        qa = np.empty(N, dtype=object)
        qda = np.empty(N, dtype=object)
        qa[:] = q
        qda[:] = qd
        M = _ozeros((N, N))
        h = _ozeros(N)
        traced(recursive.arm_terms)(qa, qda, pv, True, True, M, h, _ozeros((6, N)))
    both = tape.program([M[i, j] for i in range(N) for j in range(i, N)] + list(h))
    elastic = tape.program([M[i, j] for i in range(n, N) for j in range(N)] + list(h[n:]))
    return ArmPrograms(n, N, both, elastic, symbolic_params)
