"""socs-compiler: second order constrained systems (L, C_K, C_V) to C and numpy.

The compiler is a pipeline of stages; each is a function from one immutable
IR to the next, and :func:`socs_compiler.driver.run` returns every IR.

====================================  ==========================  ===============================
stage (module.function)               input                       output
====================================  ==========================  ===============================
``syntax.parse``                      spec text (``Source``)      ``syntax.ast.SpecAST``
``syntax.families.expand_families``   ``SpecAST``                 ``SpecAST`` (families unrolled)
``model.build_model``                 ``SpecAST``                 ``socs.SOCS``
``variational.eliminate_variations``  ``SOCS``                    ``VariationalElimination``
``structure.analyse_structure``       ``VariationalElimination``  ``StructuralAnalysis``
``reduction.reduce_equations``        ``StructuralAnalysis``      ``EquationsOfMotion``
``emit.emit``                         ``EquationsOfMotion``       ``emit.GeneratedModel`` (files)
====================================  ==========================  ===============================

- parse: lexer + Pratt parser; spec text never reaches eval/sympify.
- families: indexed families (``for i in 1..N:``, ``x[i]``, ``sum(...)``)
  unrolled into the flat spec a user would write by hand.
- model: names resolved, sympy expressions built node by node, every rule of
  docs/spec-language.md checked (Definition "dsocs" of the paper).
- variational: EL_i = d/dt dL/dq'^i - dL/dq^i projected on a fraction-free
  basis of ker V (eq. glde).
- structure: Pryce's Σ-method on N^T EL = 0 and C_K; Dulmage-Mendelsohn
  verdicts (under-/over-determined); singular locus of the system Jacobian.
- reduction: explicit elimination of algebraic coordinates, removable
  factors, index reduction, A(y) z = b(y) for the highest derivatives.
- emit: one expression IR (``expression_ir``) printed by a C99 and a numpy
  formatter into Jinja2 templates (``templates/``): NAME.h, NAME.c, NAME.py,
  NAME.json.

``socs_compiler.driver.run(path)`` runs them all, times each, and returns a
``Compilation`` holding every IR and every diagnostic.

Shared by the stages, not a stage: ``cell_shapes`` (work done once per shape
of repeated cells: differentiation, cancel, factoring, solving; a chain of N
cells pays for about one cell), ``algebra`` (targeted cancel/factor, no
blanket simplify), ``signature_matrix`` (the combinatorics of the Σ-method,
sparse), ``block_solve`` and ``cell_loops`` (the emit stage's block solve
and loops over cells).

Around the driver, not a stage: ``compile_cache`` keeps the generated files of
every compilation without errors under a hash of the spec and of the compiler,
so that ``load`` and ``socs compile``/``simulate`` of an unchanged spec skip
the stages (``$SOCS_COMPILE_CACHE=0`` turns it off).
"""

__version__ = "0.1.0"

# The public entry points, imported when first used: importing a stage (say
# socs_compiler.frontend.syntax) must not import the runtime above it.
_PUBLIC = {"load": "socs_compiler.runtime.api", "SOCSBuilder": "socs_compiler.frontend.builder",
           "run": "socs_compiler.driver"}
__all__ = ["__version__", *_PUBLIC]


def __getattr__(name):
    if name in _PUBLIC:
        import importlib
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'socs_compiler' has no attribute {name!r}")
