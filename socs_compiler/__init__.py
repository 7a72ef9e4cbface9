"""socs-compiler: second order constrained systems (L, C_K, C_V) to C and numpy.

The compiler is a pipeline of stages; each is a function from one immutable
IR to the next, and :func:`socs_compiler.driver.run` returns every IR.

=========================  ========================  ==========================
stage (module)             input                     output
=========================  ========================  ==========================
``syntax.parse``           spec text (Source)        ``syntax.ast.SpecAST``
``model.build_model``      SpecAST                   ``model.SOCS``
=========================  ========================  ==========================
"""

__version__ = "0.1.0"
