"""Code generation: equations of motion -> C99, numpy, JSON and FMU sources.

- ``expression_ir``: the one low-level expression IR with its C and numpy formatters;
- ``emit``: the functions of a model laid out by the Jinja2 templates;
- ``cell_loops``, ``normal_equations``: loops over cells, the tables of ``NAME_init``;
- ``fmu``: the FMI 2.0 model description and glue.

May import: ``socs_compiler.diagnostics``, ``socs_compiler.symbolic``,
``socs_compiler.frontend``, ``socs_compiler.analysis``.
"""
