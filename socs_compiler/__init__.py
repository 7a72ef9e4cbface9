"""socs-compiler: second order constrained systems (L, C_K, C_V) to C and numpy.

The compiler is a pipeline of stages; each is a function from one frozen IR
to the next.  :func:`socs_compiler.driver.run` calls them in order, times
each, and returns a ``Compilation`` holding every IR and every diagnostic.

===============================================  ==========================  ==================================
stage (module.function)                          input                       output
===============================================  ==========================  ==================================
``frontend.syntax.parse``                        spec text (``Source``)      ``frontend.syntax.ast.SpecAST``
``frontend.families.expand_families``            ``SpecAST``                 ``SpecAST`` (families unrolled)
``frontend.model.build_model``                   ``SpecAST``                 ``frontend.socs.SOCS``
``analysis.thermodynamics.check_structure``      ``SOCS``                    ``LegendreCheck`` (lint, Legendre)
``analysis.variational.eliminate_variations``    ``SOCS``                    ``VariationalElimination``
``analysis.structure.analyse_structure``         ``VariationalElimination``  ``StructuralAnalysis``
``analysis.reduction.reduce_equations``          ``StructuralAnalysis``      ``EquationsOfMotion``
``analysis.thermodynamics.check_thermodynamics`` ``EquationsOfMotion``       ``ThermodynamicReport``
``codegen.emit.emit``                            ``EquationsOfMotion``       ``codegen.generated.GeneratedModel``
===============================================  ==========================  ==================================

- parse: lexer + Pratt parser; spec text never reaches eval/sympify.
- families: indexed families (``for i in 1..N:``, ``x[i]``, ``sum(...)``)
  unrolled into the flat spec a user would write by hand.
- model: names resolved, sympy expressions built node by node, every rule of
  docs/spec-language.md checked (Definition "dsocs" of the paper); triples
  built from thermodynamic data (Sec. 3.4).
- variational: EL_i = d/dt dL/dq'^i - dL/dq^i projected on a fraction-free
  basis of ker V (eq. glde).
- structure: Pryce's Σ-method on N^T EL = 0 and C_K; Dulmage-Mendelsohn
  verdicts (under-/over-determined); singular locus of the system Jacobian.
- reduction: explicit elimination of algebraic coordinates, removable
  factors, index reduction, A(y) z = b(y) for the highest derivatives.
- thermodynamics: energy balance (ECP), first laws, Second Law (σ ≥ 0).
- emit: one expression IR (``codegen.expression_ir``) printed by a C99 and a
  numpy formatter into Jinja2 templates (``templates/``): NAME.h, NAME.c,
  NAME.py, NAME.json.

The folders are layers; a module imports only its own layer and those below
(``tests/test_layering.py``; docs/architecture.md):

``diagnostics`` < ``symbolic/`` (jet, algebra, cell shapes) < ``frontend/`` <
``analysis/`` < ``codegen/`` < ``driver`` < ``runtime/`` (load, build, compile
cache, simulate) < ``cli/``.  This root module holds the version and the
public entry points, imported when first used.
"""

__version__ = "0.1.0"

# The public entry points, imported when first used: importing a stage (say
# socs_compiler.frontend.syntax) must not import the runtime above it.
_PUBLIC = {"load": "socs_compiler.runtime.api", "SOCSBuilder": "socs_compiler.frontend.builder",
           "run": "socs_compiler.driver",
           **{error: "socs_compiler.runtime.errors" for error in (
               "LoadError", "BuildError", "ExtensionWarning", "UnknownNameError", "ModelError",
               "SimulationError", "InitError")}}
__all__ = ["__version__", *_PUBLIC]


def __getattr__(name):
    if name in _PUBLIC:
        import importlib
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'socs_compiler' has no attribute {name!r}")
