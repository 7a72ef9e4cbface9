"""Stage ``families``: indexed families unrolled, SpecAST -> SpecAST without families.

A chain of N cells is written once, as families over an index (docs/spec-language.md,
sec. 9):

    sizes:
        N = 1000
    coordinates M:
        for i in 1..N:
            x[i] > 0    "height of piston {i}"
    lagrangian:
        L = sum(m*x[i]'^2/2 - m*g*x[i] for i in 1..N)

This stage gives every element its own name (``x[3]`` is ``x_3``, ``y[2, 5]`` is
``y_2_5``), repeats a family's statements once per index value (labels get the
index as a suffix, ``{i}`` in a description becomes the value), writes ``sum``
out as a sum of terms, writes ``quadratic_form(M, [v1, ..., vn])`` out as the sum
of its terms (frontend/quadratic_form.py, once every element of M is declared)
and replaces indices and sizes by numbers.  The model stage
then sees a flat spec, the one the user would have written by hand: both compile
to the same equations.  Locations stay those of the family's text, so a message
about element 7 points at the line that wrote it.

Checked here: sizes are non-negative integers; an index is an integer expression
of indices and sizes (+, -, * and mod(a, b), which is folded to a number wherever
it appears, e.g. in an initial value); every element used is declared (a coordinate,
parameter or definition family covers the index); no flat name is also the name
of an element; the unrolled spec has at most MAX_ELEMENTS statements and terms.
"""

from __future__ import annotations

import dataclasses
import operator

from ..diagnostics import Diagnostics, Location
from . import quadratic_form
from .thermodynamic_form import ROLES
from .syntax import ast

# A guard against 'for i in 1..10^9': the unrolled statements and sum terms.
MAX_ELEMENTS = 1_000_000
# bound on the integers of index expressions and sizes (a product of many
# factors must not build a number too long to print)
MAX_INTEGER = 10 ** 100

# sections whose statements declare names (the head of the statement)
_DECLARING = ("coordinates", "parameters", "definitions", "subsystem", "outputs")
_SUBSYSTEM_DECLARING = ("temperature", "entropy", "energy", "intensive", "extensive")


class _Stop(Exception):
    """Abandon the unrolling after the element budget is exhausted (reported once)."""


def element_name(base: str, values: tuple[int, ...]) -> str:
    """The flat name of an element: x[3] -> x_3, y[2, 5] -> y_2_5."""
    return base + "".join(f"_{v}" for v in values)


def _ranges(values: list[int]) -> str:
    """1, 2, 3, 5 -> '1..3, 5'."""
    out: list[str] = []
    values = sorted(set(values))
    start = prev = values[0]
    for v in values[1:] + [None]:
        if v is not None and v == prev + 1:
            prev = v
            continue
        out.append(str(start) if start == prev else f"{start}..{prev}")
        if v is not None:
            start = prev = v
    return ", ".join(out)


@dataclasses.dataclass
class _Reference:
    base: str
    values: tuple[int, ...]
    location: Location


class _Unroller:
    def __init__(self, spec: ast.SpecAST, diags: Diagnostics, overrides: dict[str, int]):
        self.spec = spec
        self.diags = diags
        self.overrides = dict(overrides)
        self.sizes: dict[str, int] = {}
        self.size_locations: dict[str, Location] = {}
        self.budget = MAX_ELEMENTS
        self.references: list[_Reference] = []
        # declared elements: base -> {index values: location}; flat declared names
        self.declared: dict[str, dict[tuple[int, ...], Location]] = {}
        self.flat: dict[str, Location] = {}
        self.broken = set(spec.broken_names)
        self.broken_sizes: set[str] = set()
        # a family or sum whose range could not be evaluated was left out (reported):
        # the references are not checked then, every error would be a repeat
        self.dropped = False
        self.dropped_in_section = False           # the same, in the section being unrolled
        self.uses: dict[int, set[str]] = {}      # id of a flat statement -> families it uses
        self.kinds: dict[str, set[str]] = {}     # family -> the sections declaring its elements
        # quadratic_form(M, [...]): the calls of the statement being unrolled (None: one
        # of them is wrong, reported), the flat statements holding calls, to be expanded
        # once every element is declared
        self.quads: list[quadratic_form.Pending] | None = []
        self.pending: set[int] = set()
        self.reported: set = set()               # (matrix, index values) reported once

    # -- sizes -------------------------------------------------------------
    def read_sizes(self, section: ast.Section) -> None:
        for st in section.statements:
            if isinstance(st, ast.Family):
                self.diags.error("a 'sizes' section holds 'NAME = integer' lines, not families",
                                 st.location)
                continue
            if (not isinstance(st.expr, ast.Name) or st.value is None or st.relation is not None
                    or st.label is not None or st.target is not None):
                self.diags.error("a size is declared as 'N = 10' (a name and a non-negative "
                                 "integer)", st.location)
                continue
            name = st.expr.id
            if name in self.sizes:
                self.diags.error(f"size '{name}' declared twice", st.expr.location,
                                 notes=[("first here", self.size_locations[name])])
                continue                             # the first declaration stands
            self.broken_sizes.add(name)              # until its value is known
            overridden = name in self.overrides
            value = (self.overrides.pop(name) if overridden
                     else self.integer(st.value, {}, what="a size"))
            if overridden:                           # from the API: any object
                try:
                    if isinstance(value, bool):
                        raise TypeError
                    value = operator.index(value)    # int, numpy integers
                except TypeError:
                    self.diags.error(f"size '{name}' set to {value!r}: a size is a non-negative "
                                     "integer", st.expr.location)
                    continue
            if value is None:
                continue
            if value < 0:
                self.diags.error(f"size '{name}' {'set to' if overridden else 'is'} {value}: "
                                 "a size is a non-negative integer",
                                 st.expr.location if overridden else st.span("value"))
                continue
            self.sizes[name] = value
            self.size_locations[name] = st.expr.location
            self.broken_sizes.discard(name)

    # -- integer expressions: indices and sizes ------------------------------
    def integer(self, expr: ast.Expr, env: dict[str, int], what: str = "an index") -> int | None:
        """The value of an integer expression of indices and sizes, or None (reported)."""
        def bad(node: ast.Expr, why: str) -> None:
            self.diags.error(f"{what} is an integer expression of family indices and sizes "
                             f"(+, -, *): {why}", node.location)

        def value(node: ast.Expr) -> int | None:
            if isinstance(node, ast.Name) and node.id in self.broken_sizes and node.id not in env:
                return None                     # its own error is enough
            if isinstance(node, ast.Number):
                if not node.text.isdigit():
                    bad(node, f"'{node.text}' is not an integer")
                    return None
                return int(node.text)
            if isinstance(node, ast.Name):
                if node.id in env:
                    return env[node.id]
                if node.id in self.sizes:
                    return self.sizes[node.id]
                bad(node, f"'{node.id}' is neither an index of an enclosing 'for' nor a size")
                return None
            if isinstance(node, ast.Neg):
                v = value(node.operand)
                return None if v is None else -v
            if isinstance(node, ast.Call) and node.func == "mod":
                if len(node.args) != 2:
                    bad(node, "mod() takes two arguments, mod(a, b)")
                    return None
                a, b = value(node.args[0]), value(node.args[1])
                if a is None or b is None:
                    return None
                if b <= 0:
                    bad(node, f"mod(a, b) needs b > 0, here b = {b}")
                    return None
                return a % b                    # in 0..b-1, as for a periodic chain
            if isinstance(node, ast.BinOp) and node.op in "+-*":
                # the left spine of a + b - c * d ... in a loop (it may be long)
                spine = []
                while isinstance(node, ast.BinOp) and node.op in "+-*":
                    spine.append(node)
                    node = node.left
                values = [value(node)] + [value(n.right) for n in reversed(spine)]
                if any(v is None for v in values):
                    return None
                acc = values[0]
                for op_node, b in zip(reversed(spine), values[1:]):
                    op = op_node.op
                    acc = acc + b if op == "+" else acc - b if op == "-" else acc * b
                    if abs(acc) > MAX_INTEGER:
                        bad(op_node, f"its value is past {MAX_INTEGER:.0e}")
                        return None
                return acc
            bad(node, "this is not one")
            return None

        got = value(expr)
        if got is not None and abs(got) > MAX_INTEGER:
            bad(expr, f"its value is past {MAX_INTEGER:.0e}")
            return None
        return got

    def each_value(self, rng: ast.Range, env: dict[str, int]) -> range | None:
        if rng.index in env:
            self.diags.error(f"index '{rng.index}' is already the index of an enclosing 'for'",
                             rng.index_location)
            return None
        if rng.index in self.sizes:
            self.diags.error(f"index '{rng.index}' is also the name of a size",
                             rng.index_location, notes=[("declared here", self.size_locations[rng.index])])
            return None
        first = self.integer(rng.first, env, "the first index")
        last = self.integer(rng.last, env, "the last index")
        if first is None or last is None:
            self.dropped = True
            return None
        return range(first, last + 1)           # lazy (spend() bounds it first); empty when last < first

    def spend(self, n: int, loc: Location) -> None:
        self.budget -= n
        if self.budget < 0:
            self.diags.error(f"the families unroll to more than {MAX_ELEMENTS} statements and "
                             "terms; the compiler's limit", loc)
            raise _Stop()

    # -- expressions ---------------------------------------------------------
    def expr(self, node: ast.Expr, env: dict[str, int]) -> ast.Expr:
        e = self.expr
        if isinstance(node, ast.Indexed):
            values = [self.integer(i, env) for i in node.indices]
            if any(v is None for v in values):
                # reported; later stages must not call the placeholder unknown
                self.broken.add(node.base + "_")
                return ast.Name(node.base + "_", node.location)
            vals = tuple(values)
            if any(v < 0 for v in vals):
                self.diags.error(f"{node.base}[{', '.join(map(str, vals))}]: an index is not "
                                 "negative", node.location)
            self.references.append(_Reference(node.base, vals, node.location))
            return ast.Name(element_name(node.base, vals), node.location)
        if isinstance(node, ast.Name):
            if node.id in env:
                return self.number(env[node.id], node.location)
            if node.id in self.sizes:
                return self.number(self.sizes[node.id], node.location)
            return node
        if isinstance(node, ast.Sum):
            values = self.each_value(node.range, env)
            if not values:
                return ast.Number("0", node.location)
            self.spend(max(0, values.stop - values.start), node.location)
            terms = [e(node.body, {**env, node.range.index: v}) for v in values]
            out = terms[0]
            for term in terms[1:]:
                out = ast.BinOp("+", out, term, node.location)
            return out
        if isinstance(node, ast.BinOp):
            # the left spine in a loop: an unrolled sum is a chain as long as its family
            spine = []
            while isinstance(node, ast.BinOp):
                spine.append(node)
                node = node.left
            out = e(node, env)
            for op_node in reversed(spine):
                out = ast.BinOp(op_node.op, out, e(op_node.right, env), op_node.location)
            return out
        if isinstance(node, ast.Neg):
            return ast.Neg(e(node.operand, env), node.location)
        if isinstance(node, ast.Call) and node.func == quadratic_form.QUADRATIC_FORM:
            if not quadratic_form.check_call(node, self.diags):
                self.quads = None
                return ast.Number("0", node.location)
            matrix, vector = node.args
            entries = []
            for v in vector.items:
                if isinstance(v, ast.ListFor):              # [body for i in a..b]
                    values = self.each_value(v.range, env)
                    if values is None:                      # reported
                        self.quads = None
                        return ast.Number("0", node.location)
                    self.spend(max(0, values.stop - values.start), v.location)
                    entries += [e(v.body, {**env, v.range.index: k}) for k in values]
                else:
                    entries.append(e(v, env))
            if not entries:
                self.diags.error(f"the list of {quadratic_form.USAGE} is empty (its range has "
                                 "no index)", vector.location)
                self.quads = None
                return ast.Number("0", node.location)
            self.spend(len(entries), node.location)  # its terms: at expansion
            q = quadratic_form.Pending(matrix.id, matrix.location, tuple(entries), node.location)
            if self.quads is not None:
                self.quads.append(q)
            return q
        if isinstance(node, ast.Call) and node.func == "mod":
            # mod() belongs to the index language: folded to a number here
            v = self.integer(node, env, "an argument of mod()")
            return self.number(0 if v is None else v, node.location)
        if isinstance(node, ast.Call):
            return ast.Call(node.func, tuple(e(a, env) for a in node.args), node.location)
        if isinstance(node, ast.Derivative):
            return ast.Derivative(e(node.operand, env), node.order, node.location)
        if isinstance(node, ast.Variation):
            return ast.Variation(e(node.operand, env), node.location)
        return node                                     # Number

    @staticmethod
    def number(value: int, loc: Location) -> ast.Expr:
        if value < 0:
            return ast.Neg(ast.Number(str(-value), loc), loc)
        return ast.Number(str(value), loc)

    # -- statements ------------------------------------------------------------
    def statements(self, section: ast.Section, items, env: dict[str, int], suffix: str):
        out: list[ast.Statement] = []
        for item in items:
            if isinstance(item, ast.Family):
                values = self.each_value(item.range, env)
                if values is None:
                    self.dropped_in_section = True
                    continue
                self.spend(max(0, values.stop - values.start), item.location)
                for v in values:
                    out += self.statements(section, item.statements, {**env, item.range.index: v},
                                           f"{suffix}_{v}")
                continue
            flat = self.statement(section, item, env, suffix)
            if flat is None:
                self.dropped_in_section = True
            else:
                out.append(flat)
        return out

    def statement(self, section: ast.Section, st: ast.Statement, env: dict[str, int],
                  suffix: str) -> ast.Statement | None:
        e = lambda node: None if node is None else self.expr(node, env)  # noqa: E731
        label = st.label
        role_line = section.kind == "subsystem" and label in ROLES
        if label is not None and suffix and not role_line:
            label = label + suffix                       # gas_law -> gas_law_3
        description = st.description
        if description is not None:
            for name, v in env.items():
                description = description.replace("{" + name + "}", str(v))
        declares = section.kind in _DECLARING and (section.kind != "subsystem"
                                                  or st.label in _SUBSYSTEM_DECLARING)
        before = len(self.references)
        self.quads = []
        head = e(st.expr)
        if declares and isinstance(st.expr, ast.Indexed):
            if len(self.references) == before:           # its index was wrong (reported):
                self.broken.add(st.expr.base)            # leave it out, and quiet its uses
                return None
            ref = self.references.pop()                  # the head declares, it does not use
            self.declared.setdefault(ref.base, {}).setdefault(ref.values, ref.location)
            self.kinds.setdefault(ref.base, set()).add(section.kind)
        elif declares and isinstance(st.expr, ast.Name) and isinstance(head, ast.Name):
            self.flat.setdefault(head.id, head.location)
        flat = dataclasses.replace(st, label=label, expr=head, bound=e(st.bound),
                                   value=e(st.value), target=e(st.target),
                                   description=description)
        self.uses[id(flat)] = {ref.base for ref in self.references[before:]}
        if self.quads is None:                           # a wrong quadratic_form() (reported)
            if isinstance(head, ast.Name):
                self.broken.add(head.id)
            return None
        if self.quads:
            self.uses[id(flat)] |= {q.matrix for q in self.quads}
            self.pending.add(id(flat))
        return flat

    # -- the whole tree --------------------------------------------------------
    def run(self) -> ast.SpecAST:
        spec = self.spec
        for section in spec.sections:
            if section.kind == "sizes":
                self.read_sizes(section)
        where = next((sec.location for sec in spec.sections if sec.kind == "sizes"),
                     spec.name_location)
        for name in sorted(self.overrides):
            self.diags.error(f"no size '{name}' in the spec's 'sizes' section "
                             f"(sizes: {', '.join(self.sizes) or 'none'})", where)
        sections: list[ast.Section] = []
        try:
            for section in spec.sections:
                if section.kind == "sizes":
                    continue
                self.dropped_in_section = False
                flat = self.statements(section, section.statements, {}, "")
                broken = section.broken + sum(f.broken for f in _families(section.statements))
                broken += self.dropped_in_section       # not "empty": its family was left out
                if not flat and not broken and section.statements:
                    sizes = ", ".join(f"{k} = {v}" for k, v in self.sizes.items())
                    self.diags.error(f"section '{section.kind}"
                                     f"{' ' + section.group if section.group else ''}' has no "
                                     f"statement once its families are unrolled ({sizes})",
                                     section.location)
                    broken = 1                          # reported: not "empty section" again
                sections.append(dataclasses.replace(section, statements=tuple(flat),
                                                    broken=broken))
        except _Stop:
            return None
        self.check_references()
        # a statement using a family whose declaration had an error is left out: the
        # model stage would only report its elements as unknown
        lost = {b for b in self.broken if b not in self.declared}
        kept = []
        for section in sections:
            statements = tuple(st for st in section.statements
                               if not (self.uses.get(id(st), set()) & lost))
            statements = self.expand_quadratic_forms(statements)
            dropped = len(section.statements) - len(statements)
            kept.append(dataclasses.replace(section, statements=statements,
                                            broken=section.broken + dropped)
                        if len(statements) != len(section.statements)
                        or any(a is not b for a, b in zip(statements, section.statements))
                        else section)
        return dataclasses.replace(spec, sections=tuple(kept),
                                   broken_names=frozenset(self.broken), families=False)

    def expand_quadratic_forms(self, statements):
        """The statements with their quadratic_form() calls written out; a statement
        whose call is wrong is left out (reported)."""
        if not self.pending:
            return statements
        out = []

        def one(q: quadratic_form.Pending):
            if self.dropped and q.matrix not in self.declared:
                return None                     # its family was left out (reported)
            self.budget -= len(self.declared.get(q.matrix, ()))
            if self.budget < 0:
                if self.budget + len(self.declared[q.matrix]) >= 0:     # reported once
                    self.diags.error(f"the families unroll to more than {MAX_ELEMENTS} "
                                     "statements and terms; the compiler's limit", q.location)
                return None
            return quadratic_form.expand(q, self.declared.get(q.matrix),
                                         self.kinds.get(q.matrix, set()),
                                         self.flat.get(q.matrix), self.diags, self.reported)
        for st in statements:
            if id(st) not in self.pending:
                out.append(st)
                continue
            parts = {part: getattr(st, part) for part in ("expr", "bound", "value", "target")}
            got = {part: quadratic_form.resolve(node, one) for part, node in parts.items()}
            if any(got[part] is None for part, node in parts.items() if node is not None):
                if isinstance(st.expr, ast.Name):
                    self.broken.add(st.expr.id)     # quiet its uses
                continue
            out.append(dataclasses.replace(st, **got))
        return tuple(out)

    def check_references(self) -> None:
        if self.dropped:
            self.broken.update(element_name(r.base, r.values) for r in self.references)
            return
        for name, loc in self.flat.items():
            if name in self.sizes:
                self.diags.error(f"'{name}' is the name of a size and cannot be declared again",
                                 loc, notes=[("size declared here", self.size_locations[name])])
        elements = {element_name(base, values): (base, values, loc)
                    for base, got in self.declared.items() for values, loc in got.items()}
        for name, loc in self.flat.items():
            if name in elements:
                base, values, at = elements[name]
                self.diags.error(f"'{name}' is also the name of the element "
                                 f"{base}[{', '.join(map(str, values))}]; rename one of them",
                                 loc, notes=[("element declared here", at)])
        for ref in self.references:
            got = self.declared.get(ref.base)
            shown = f"{ref.base}[{', '.join(map(str, ref.values))}]"
            if got is None:
                if ref.base in self.broken:         # its declaration had a syntax error
                    self.broken.add(element_name(ref.base, ref.values))
                    continue
                if ref.base in self.flat:
                    self.diags.error(f"'{ref.base}' is not an indexed family: write {ref.base} "
                                     "without an index", ref.location,
                                     notes=[("declared here", self.flat[ref.base])])
                else:
                    self.diags.error(f"unknown indexed family '{ref.base}' in {shown}",
                                     ref.location)
                continue
            if ref.values in got:
                continue
            arity = {len(v) for v in got}
            if len(ref.values) not in arity:
                self.diags.error(f"{shown}: the family {ref.base} takes {min(arity)} "
                                 f"ind{'ex' if min(arity) == 1 else 'ices'}", ref.location,
                                 notes=[("declared here", next(iter(got.values())))])
                continue
            if arity == {1}:
                have = f"its elements are {ref.base}[{_ranges([v[0] for v in got])}]"
            else:
                have = f"it has {len(got)} elements"
            self.diags.error(f"{shown} is not declared: {have}", ref.location,
                             notes=[("declared here", next(iter(got.values())))])


def _families(items) -> list[ast.Family]:
    out = []
    for item in items:
        if isinstance(item, ast.Family):
            out.append(item)
            out += _families(item.statements)
    return out


def expand_families(spec: ast.SpecAST, diags: Diagnostics,
                    sizes: dict[str, int] | None = None) -> ast.SpecAST | None:
    """Stage ``families``: the spec with its families unrolled (sizes: overrides of
    the 'sizes' section, e.g. from ``socs compile --size N=100``); None when the
    unrolled spec would exceed MAX_ELEMENTS (reported)."""
    if not spec.families:
        if sizes:
            diags.error(f"no size '{sorted(sizes)[0]}': the spec has no 'sizes' section",
                        spec.name_location)
        return spec
    return _Unroller(spec, diags, sizes or {}).run()


__all__ = ["MAX_ELEMENTS", "element_name", "expand_families"]
