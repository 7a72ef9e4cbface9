"""Recursive-descent parser with a Pratt expression parser for .socs files.

Stage ``parse``: Source -> SpecAST.  The grammar is the EBNF of
docs/spec-language.md.  Spec text is never handed to eval, exec, sympify or
parse_expr: this module only builds plain syntax trees.
"""

from __future__ import annotations

import difflib

from ...diagnostics import Diagnostics, Location, Source
from . import ast
from .lexer import SECTION_WORDS, Token, tokenize
from .unit_brackets import (UNIT_SECTIONS, is_unit_bracket, read_unit, time_unit_line,
                            unit_after_description)

GROUPS = ("M", "T")
RELATIONS = (">", ">=", "<", "<=")

# Binding powers (Pratt): sums < products < unary minus < powers < postfix '.
_INFIX = {"+": 10, "-": 10, "*": 20, "/": 20, "^": 30, "**": 30}
_UNARY = 25
_POWER_RIGHT = 29            # right associative: a^b^c = a^(b^c)

# Nesting of expressions: parentheses, calls, unary signs, the exponents of
# a^b^c, the right operands of binary operators (docs/spec-language.md,
# "Limits").  The parser and the stages after it recurse once or a few times
# per level (sympy's diff six frames per level): 100 levels stay well inside
# Python's recursion limit, and no physical formula comes near it.
MAX_NESTING_DEPTH = 100

# quadratic_form(M, [v1, ..., vn]): the one call whose argument may be a list
# (docs/spec-language.md, sec. 9; expanded by the families stage)
QUADRATIC_FORM = "quadratic_form"


class _Abort(Exception):
    """Raised to abandon the current statement after an error was reported."""


class Parser:
    def __init__(self, source: Source, diags: Diagnostics):
        self.source = source
        self.diags = diags
        self.tokens: list[Token] = tokenize(source, diags)
        self.pos = 0
        self.depth = 0                  # of parse_expression calls (MAX_NESTING_DEPTH)
        self.broken: set[str] = set()
        self.families = False           # a 'sizes' section, 'for', x[i] or sum(... for ...)
        self.units = False              # statements of this section may end with a unit
        self.time_unit: ast.Unit | None = None

    # -- token helpers ---------------------------------------------------
    @property
    def tok(self) -> Token:
        return self.tokens[self.pos]

    def peek(self, k: int = 1) -> Token:
        return self.tokens[min(self.pos + k, len(self.tokens) - 1)]

    def advance(self) -> Token:
        tok = self.tokens[self.pos]
        if tok.kind != "EOF":
            self.pos += 1
        return tok

    def fail(self, message: str, tok: Token | None = None, notes=()) -> None:
        tok = tok or self.tok
        self.diags.error(message, tok.location, notes)
        raise _Abort()

    def fail_unclosed(self, open_tok: Token) -> None:
        """At a token that should be ')': the error, unless the lexer reported the '('."""
        if self.diags.has_error_at(open_tok.location):
            raise _Abort()                  # "unclosed '('" is already there
        if self.tok.kind in ("NEWLINE", "EOF"):
            self.fail("unclosed '('", open_tok)

    def describe(self, tok: Token) -> str:
        if tok.kind == "NEWLINE":
            return "end of line"
        if tok.kind == "EOF":
            return "end of file"
        if tok.kind == "STRING":
            return "a string"
        return f"'{tok.text}'"

    def expect_op(self, op: str, what: str) -> Token:
        if not self.tok.is_op(op):
            self.fail(f"expected '{op}' {what}, found {self.describe(self.tok)}")
        return self.advance()

    def skip_line(self) -> None:
        while self.tok.kind not in ("NEWLINE", "EOF"):
            self.advance()
        if self.tok.kind == "NEWLINE":
            self.advance()

    def skip_blank(self) -> None:
        while self.tok.kind == "NEWLINE":
            self.advance()

    # -- file ------------------------------------------------------------
    def parse(self) -> ast.SpecAST:
        self.skip_blank()
        name = desc = None
        name_loc = None
        if self.tok.kind == "EOF":
            self.diags.error("empty file: a spec starts with 'system NAME \"description\"'",
                             Location(self.source, 1, 1))
            return ast.SpecAST(self.source, None, None, None, ())
        try:
            name, name_loc, desc = self.parse_header()
        except _Abort:
            self.skip_line()
        sections: list[ast.Section] = []
        while self.tok.kind != "EOF":
            self.skip_blank()
            if self.tok.kind == "EOF":
                break
            if self.tok.kind == "ERROR":
                self.skip_line()                # reported by the lexer
            elif self.at_section_header():
                sections.append(self.parse_section())
            elif self.tok.kind == "IDENT" and self.tok.text == "time" and self.peek().is_op("["):
                time_unit_line(self, _Abort)
            elif (meant := self.misspelt_section_header()) is not None:
                sections.append(self.parse_section(meant))
            else:
                tok = self.tok
                if tok.kind == "IDENT" and tok.text == "system":
                    self.diags.error("a spec holds one system; a second 'system' line", tok.location)
                else:
                    self.diags.error(
                        f"expected a section header (one of {', '.join(SECTION_WORDS)} followed by "
                        f"':'), found {self.describe(tok)}", tok.location)
                self.skip_line()
        return ast.SpecAST(self.source, name, name_loc, desc, tuple(sections),
                           frozenset(self.broken), self.families, self.time_unit)

    def parse_header(self):
        tok = self.tok
        if tok.kind == "ERROR":
            raise _Abort()                      # reported by the lexer
        if not (tok.kind == "IDENT" and tok.text == "system"):
            self.fail(f"a spec starts with 'system NAME \"description\"', found {self.describe(tok)}")
        self.advance()
        if self.tok.kind != "IDENT":
            self.fail(f"expected the system's name after 'system', found {self.describe(self.tok)}")
        name_tok = self.advance()
        desc = None
        if self.tok.kind == "STRING":
            desc = self.advance().text
        if self.tok.kind not in ("NEWLINE", "EOF"):
            self.fail(f"unexpected {self.describe(self.tok)} after the system's name")
        self.skip_line()
        return name_tok.text, name_tok.location, desc

    def at_section_header(self) -> bool:
        tok = self.tok
        if tok.kind != "IDENT" or tok.text not in SECTION_WORDS:
            return False
        nxt = self.peek()
        if nxt.is_op(":"):
            return True
        return nxt.kind == "IDENT" and self.peek(2).is_op(":")

    def misspelt_section_word(self) -> str | None:
        """At a line 'WORD:' or 'WORD NAME:' whose WORD is close to a section word
        (paramters:, kinematc:, coordinats M:): the section word meant, else None.
        Such a line is never a statement (a label without its equation)."""
        tok = self.tok
        if tok.kind != "IDENT" or tok.text in SECTION_WORDS:
            return None
        nxt = self.peek()
        k = 1 if nxt.is_op(":") else 2 if nxt.kind == "IDENT" and self.peek(2).is_op(":") else 0
        if not k or self.peek(k + 1).kind not in ("NEWLINE", "EOF"):
            return None
        close = difflib.get_close_matches(tok.text.lower(), SECTION_WORDS, n=1, cutoff=0.75)
        return close[0] if close else None

    def misspelt_section_header(self) -> str | None:
        """A misspelt section header here, reported: the section word meant (the
        section is then read as that one, without follow-on errors), else None."""
        meant = self.misspelt_section_word()
        if meant is not None:
            self.diags.error(f"unknown section '{self.tok.text}'; did you mean '{meant}'?",
                             self.tok.location)
        return meant

    def parse_section(self, meant: str | None = None) -> ast.Section:
        head = self.advance()
        if meant is not None:               # a misspelt header, reported: read as meant
            head = Token(head.kind, meant, head.location)
        group = None
        if head.text == "subsystem":
            # 'subsystem NAME:': the name goes in Section.group
            if self.tok.kind != "IDENT":
                self.diags.error("name the subsystem: 'subsystem gas:'", head.location)
            else:
                group = self.advance().text
        elif self.tok.kind == "IDENT":
            gtok = self.advance()
            if head.text != "coordinates":
                self.diags.error(f"section '{head.text}' takes no group", gtok.location)
            elif gtok.text not in GROUPS:
                self.diags.error(f"coordinate group must be M (mechanical) or T (thermodynamic), "
                                 f"not '{gtok.text}'", gtok.location)
            else:
                group = gtok.text
        elif head.text == "coordinates":
            self.diags.error("say which group: 'coordinates M:' (mechanical) or "
                             "'coordinates T:' (thermodynamic)", head.location)
        self.advance()  # ':'
        if self.tok.kind not in ("NEWLINE", "EOF"):
            self.diags.error(f"unexpected {self.describe(self.tok)} after section header; "
                             "statements go on the following lines", self.tok.location)
        self.skip_line()
        if head.text == "sizes":
            self.families = True
        self.units = head.text in UNIT_SECTIONS
        statements, broken = self.parse_items(None)
        self.units = False
        return ast.Section(head.text, group, tuple(statements), head.location, broken)

    def parse_items(self, for_tok: Token | None):
        """The statements of a section, or of a family's body: the lines indented
        deeper than its 'for' (for_tok); a syntax error costs one statement."""
        items: list[ast.Statement | ast.Family] = []
        broken = 0
        while True:
            self.skip_blank()
            if self.tok.kind == "EOF" or self.at_section_header():
                break
            if self.misspelt_section_word() is not None:
                break
            if self.tok.kind == "IDENT" and self.tok.text == "system":
                break
            if for_tok is not None and self.tok.location.col <= for_tok.location.col:
                break
            start = self.tok
            if start.kind == "ERROR":
                broken += 1                     # a line the lexer could not read (reported)
                self.skip_line()
                continue
            if start.kind == "IDENT" and start.text == "for":
                family = self.parse_family()
                if family is None:
                    broken += 1
                else:
                    items.append(family)
                continue
            try:
                items.append(self.parse_statement())
            except _Abort:
                broken += 1
                if start.kind == "IDENT":
                    self.broken.add(start.text)
                self.skip_line()
        return items, broken

    # -- indexed families (docs/spec-language.md, sec. 9) --------------------
    def parse_range(self, for_tok: Token) -> ast.Range:
        """'i in first..last' after 'for'."""
        if self.tok.kind != "IDENT":
            self.fail(f"expected the index after 'for', as in 'for i in 1..N', "
                      f"found {self.describe(self.tok)}")
        index = self.advance()
        if not (self.tok.kind == "IDENT" and self.tok.text == "in"):
            self.fail(f"expected 'in' after 'for {index.text}', as in 'for {index.text} in 1..N', "
                      f"found {self.describe(self.tok)}")
        self.advance()
        first = self.parse_expression(0)
        self.expect_op("..", "between the first and the last index, as in 'for i in 1..N'")
        last = self.parse_expression(0)
        return ast.Range(index.text, index.location, first, last, for_tok.location)

    def parse_family(self) -> ast.Family | None:
        """'for i in first..last:' and its indented body; None after a broken header
        (the body is skipped: its indices would only give more errors)."""
        self.families = True
        for_tok = self.advance()
        try:
            rng = self.parse_range(for_tok)
            self.expect_op(":", "at the end of 'for ... in first..last'")
            if self.tok.kind not in ("NEWLINE", "EOF"):
                self.fail(f"unexpected {self.describe(self.tok)} after 'for ...:'; the family's "
                          "statements go on the following lines, indented")
        except _Abort:
            self.skip_line()
            while True:
                self.skip_blank()
                if (self.tok.kind == "EOF" or self.at_section_header()
                        or self.tok.location.col <= for_tok.location.col):
                    return None
                if self.tok.kind == "IDENT":
                    self.broken.add(self.tok.text)  # declared in the skipped body
                self.skip_line()
        self.skip_line()
        body, broken = self.parse_items(for_tok)
        if not body and not broken:
            self.diags.error("empty family: indent its statements under 'for ...:'",
                             for_tok.location)
            broken = 1                          # its section is not "empty": it is broken
        return ast.Family(rng, tuple(body), for_tok.location, broken)

    # -- statements ------------------------------------------------------
    def parse_statement(self) -> ast.Statement:
        first = self.tok
        label = label_loc = None
        if first.kind == "IDENT" and self.peek().is_op(":"):
            label, label_loc = first.text, first.location
            self.advance()
            self.advance()
        body_start = self.tok
        expr, expr_span = self.parse_spanned()
        if self.tok.is_op(":") and isinstance(expr, ast.Indexed):
            self.diags.error(f"a label is a plain name: in a family, '{expr.base}:' labels the "
                             f"statements {expr.base}_1, {expr.base}_2, ... (the index is added)",
                             expr.location)
            raise _Abort()
        target = arrow_loc = None
        if self.tok.is_op("->"):
            # 'source -> target = rate' (heat), 'subsystem -> coordinate = force' (forces)
            arrow_loc = self.advance().location
            target = self.parse_expression(0)
        relation = bound = rel_loc = bound_span = None
        if self.tok.kind == "OP" and self.tok.text in RELATIONS:
            rel = self.advance()
            relation, rel_loc = rel.text, rel.location
            bound, bound_span = self.parse_spanned()
        elif self.tok.is_op("==", "!="):
            self.fail(f"'{self.tok.text}' is not an operator of the language; "
                      "an equation is written 'lhs = rhs'")
        value = eq_loc = value_span = None
        if self.tok.is_op("="):
            eq_loc = self.advance().location
            value, value_span = self.parse_spanned()
            if self.tok.is_op("="):
                self.fail("an equation has a single '='")
        body_span = body_start.location.to(self.tokens[self.pos - 1].location)
        unit = None
        if self.tok.is_op("[") and self.units:
            unit = read_unit(self)
        elif self.tok.is_op("["):
            self.fail("a unit [...] is given only in a declaration (a coordinate, parameter, "
                      "definition or output)")
        desc = None
        if self.tok.kind == "STRING":
            desc = self.advance().text
        if self.tok.is_op("[") and self.units:
            unit_after_description(self)
        if self.tok.kind not in ("NEWLINE", "EOF"):
            self.fail(f"unexpected {self.describe(self.tok)}; expected end of line")
        self.skip_line()
        return ast.Statement(label, label_loc, expr, relation, bound, rel_loc, value, eq_loc,
                             desc, first.location, expr_span, bound_span, value_span, body_span,
                             target, arrow_loc, unit)

    def parse_spanned(self) -> tuple[ast.Expr, Location]:
        """An expression and the span of its tokens (on its first line)."""
        start = self.tok
        expr = self.parse_expression(0)
        return expr, start.location.to(self.tokens[self.pos - 1].location)

    # -- expressions (Pratt) -----------------------------------------------
    def parse_expression(self, rbp: int) -> ast.Expr:
        if self.depth >= MAX_NESTING_DEPTH:
            self.fail(f"expression nested too deeply (more than {MAX_NESTING_DEPTH} levels of "
                      "parentheses, calls, signs and powers); split it with definitions")
        self.depth += 1
        try:
            return self._parse_expression(rbp)
        finally:
            self.depth -= 1

    def _parse_expression(self, rbp: int) -> ast.Expr:
        left = self.parse_prefix()
        while True:
            tok = self.tok
            if tok.kind == "PRIME":
                self.advance()
                loc = (left.location.to(tok.location) if isinstance(left, (ast.Name, ast.Indexed))
                       else tok.location)
                left = self.derivative(left, len(tok.text), loc)
                continue
            if tok.kind == "OP" and tok.text in _INFIX:
                lbp = _INFIX[tok.text]
                if lbp <= rbp:
                    break
                self.advance()
                if tok.text in ("^", "**"):
                    right = self.parse_expression(_POWER_RIGHT)
                    left = ast.BinOp("^", left, right, tok.location)
                else:
                    right = self.parse_expression(lbp)
                    left = ast.BinOp(tok.text, left, right, tok.location)
                continue
            if tok.kind == "IDENT" and tok.text == "for":
                break                       # sum(body for i in ...)
            if tok.kind in ("IDENT", "NUMBER", "DELTA") or tok.is_op("("):
                self.fail(f"missing operator before {self.describe(tok)}")
            break
        return left

    def derivative(self, operand: ast.Expr, order: int, loc: Location) -> ast.Expr:
        if isinstance(operand, ast.Derivative):
            return ast.Derivative(operand.operand, operand.order + order, operand.location)
        return ast.Derivative(operand, order, loc)

    def parse_prefix(self) -> ast.Expr:
        tok = self.tok
        if tok.kind == "NUMBER":
            self.advance()
            return ast.Number(tok.text, tok.location)
        if tok.kind == "IDENT":
            self.advance()
            if self.tok.is_op("("):
                return self.parse_call(tok)
            if self.tok.is_op("[") and not (self.units and is_unit_bracket(self.tokens, self.pos)):
                return self.parse_indexed(tok)
            return ast.Name(tok.text, tok.location)
        if tok.kind == "DELTA":
            self.advance()
            nxt = self.tok
            if nxt.kind == "IDENT" and self.peek().is_op("["):
                self.advance()
                inner = self.parse_indexed(nxt)
                return ast.Variation(inner, tok.location.to(inner.location))
            if nxt.kind == "IDENT" and not self.peek().is_op("("):
                self.advance()
                return ast.Variation(ast.Name(nxt.text, nxt.location), tok.location.to(nxt.location))
            if nxt.is_op("("):
                open_tok = self.advance()
                inner = self.parse_expression(0)
                if not self.tok.is_op(")"):
                    self.fail_unclosed(open_tok)
                self.expect_op(")", "to close δ(")
                return ast.Variation(inner, tok.location)
            self.fail(f"'δ' must be followed by a coordinate, as in δx, found {self.describe(nxt)}")
        if tok.is_op("("):
            self.advance()
            if self.tok.is_op(")"):
                self.fail("empty parentheses")
            inner = self.parse_expression(0)
            if not self.tok.is_op(")"):
                self.fail_unclosed(tok)
                self.fail(f"expected ')', found {self.describe(self.tok)}",
                          notes=[("to match this '('", tok.location)])
            self.advance()
            return inner
        if tok.is_op("-"):
            self.advance()
            return ast.Neg(self.parse_expression(_UNARY), tok.location)
        if tok.is_op("+"):
            self.advance()
            return self.parse_expression(_UNARY)
        if tok.is_op(")"):
            self.fail("unmatched ')'")
        if tok.kind in ("NEWLINE", "EOF"):
            self.fail(f"expected an expression, found {self.describe(tok)}")
        if tok.kind == "PRIME":
            self.fail("a derivative mark ' must follow a name or a closing parenthesis")
        if tok.is_op("["):
            self.fail(f"a list [ ... ] is only allowed as the second argument of {QUADRATIC_FORM}, "
                      f"as in {QUADRATIC_FORM}(M, [x', y'])")
        if tok.kind == "STRING":
            self.fail("a string is not an expression (descriptions go at the end of a line)")
        self.fail(f"expected an expression, found {self.describe(tok)}")
        raise AssertionError  # unreachable

    def parse_indexed(self, name_tok: Token) -> ast.Indexed:
        """x[i], x[i + 1], x[i, j], at the '['."""
        self.families = True
        open_tok = self.advance()
        if self.tok.is_op("]"):
            self.fail(f"empty index: write {name_tok.text}[i]")
        indices = [self.parse_expression(0)]
        while self.tok.is_op(","):
            self.advance()
            indices.append(self.parse_expression(0))
        if not self.tok.is_op("]"):
            if self.diags.has_error_at(open_tok.location):
                raise _Abort()
            self.fail(f"expected ']' to close {name_tok.text}[, found {self.describe(self.tok)}",
                      notes=[("to match this '['", open_tok.location)])
        close = self.advance()
        return ast.Indexed(name_tok.text, tuple(indices), name_tok.location.to(close.location))

    def parse_list(self, name_tok: Token) -> ast.ListExpr:
        """[v1, ..., vn], the second argument of quadratic_form(M, [...]), at the '['."""
        open_tok = self.tok
        if name_tok.text != QUADRATIC_FORM:
            hint = (f"; did you mean '{QUADRATIC_FORM}'?"
                    if difflib.get_close_matches(name_tok.text, [QUADRATIC_FORM], n=1, cutoff=0.75)
                    else "")
            self.fail(f"a list [ ... ] is only allowed as the second argument of {QUADRATIC_FORM}, "
                      f"not of {name_tok.text}(){hint}")
        self.advance()
        if self.tok.is_op("]"):
            self.fail(f"empty list: {QUADRATIC_FORM}(M, [v1, ..., vn]) takes n >= 1 entries")
        items = [self.parse_expression(0)]
        if self.tok.kind == "IDENT" and self.tok.text == "for":
            # [body for i in first..last]: the entries of a family (expanded by families)
            self.families = True
            body = items[0]
            items = [ast.ListFor(body, self.parse_range(self.advance()), body.location)]
        while self.tok.is_op(",") and not isinstance(items[0], ast.ListFor):
            self.advance()
            items.append(self.parse_expression(0))
        if not self.tok.is_op("]"):
            if self.diags.has_error_at(open_tok.location):
                raise _Abort()
            self.fail(f"expected ',' or ']' in the list of {QUADRATIC_FORM}(), "
                      f"found {self.describe(self.tok)}", notes=[("to match this '['", open_tok.location)])
        close = self.advance()
        if not self.tok.is_op(",", ")"):
            self.fail(f"the list [ ... ] is the whole second argument of {QUADRATIC_FORM}(M, [...]), "
                      f"found {self.describe(self.tok)} after it")
        return ast.ListExpr(tuple(items), open_tok.location.to(close.location))

    def parse_sum(self, name_tok: Token) -> ast.Expr:
        """sum(body for i in first..last), after 'sum('."""
        self.families = True
        body = self.parse_expression(0)
        if not (self.tok.kind == "IDENT" and self.tok.text == "for"):
            self.fail(f"expected 'for' in sum(): write sum(body for i in first..last), "
                      f"found {self.describe(self.tok)}")
        rng = self.parse_range(self.advance())
        if not self.tok.is_op(")"):
            self.fail(f"expected ')' to close sum(, found {self.describe(self.tok)}")
        self.advance()
        return ast.Sum(body, rng, name_tok.location)

    def parse_call(self, name_tok: Token) -> ast.Expr:
        open_tok = self.advance()  # '('
        if name_tok.text == "sum":
            return self.parse_sum(name_tok)
        args: list[ast.Expr] = []
        if name_tok.text == QUADRATIC_FORM:
            self.families = True        # expanded by the families stage
        if not self.tok.is_op(")"):
            while True:
                if len(args) == 1 and self.tok.is_op("["):
                    args.append(self.parse_list(name_tok))
                else:
                    args.append(self.parse_expression(0))
                if self.tok.is_op(","):
                    self.advance()
                    continue
                break
        if not self.tok.is_op(")"):
            self.fail_unclosed(open_tok)
            self.fail(f"expected ',' or ')' in the arguments of {name_tok.text}(), "
                      f"found {self.describe(self.tok)}")
        self.advance()
        fname = name_tok.text
        if fname == "der":
            return self.make_der(name_tok, args)
        if fname == "delta":
            if len(args) != 1:
                self.fail("delta() takes one argument", name_tok)
            return ast.Variation(args[0], name_tok.location)
        return ast.Call(fname, tuple(args), name_tok.location)

    def make_der(self, name_tok: Token, args: list[ast.Expr]) -> ast.Expr:
        if len(args) not in (1, 2):
            self.fail("der() takes one or two arguments: der(x) or der(x, 2)", name_tok)
        order = 1
        if len(args) == 2:
            arg = args[1]
            if not (isinstance(arg, ast.Number) and arg.text.isdigit() and 1 <= len(arg.text) <= 3):
                self.diags.error("the order in der(x, n) must be a positive integer literal",
                                 arg.location)
                raise _Abort()
            order = int(arg.text)
            if order < 1:
                self.diags.error("the order in der(x, n) must be at least 1", arg.location)
                raise _Abort()
        return self.derivative(args[0], order, name_tok.location)


def parse(source: Source, diags: Diagnostics) -> ast.SpecAST:
    """Stage ``parse``: the syntax tree of a source; errors go to ``diags``."""
    return Parser(source, diags).parse()
