"""The front end: spec text -> syntax tree -> families unrolled -> the SOCS model.

- ``syntax``: lexer, Pratt parser, syntax tree (stage ``parse``);
- ``families``: indexed families unrolled (stage ``families``);
- ``socs``: the SOCS IR, the model stage's output (what the analysis imports);
- ``model``: stage ``model``, sections and statements -> SOCS; it owns
  ``expressions`` (syntax-tree expressions -> sympy) and
  ``thermodynamic_assembly`` (the subsystem, heat and forces sections);
- ``rules``: the names and limits of the language, shared with ``builder``;
- ``builder``: ``SOCSBuilder``, a SOCS from sympy expressions (the Python API);
- ``thermodynamic_form``: triples built from subsystems, forces and heat flows;
- ``spec_text``: a SOCS printed back as a hand-written spec (``socs check --expand``).

May import: ``socs_compiler.diagnostics``, ``socs_compiler.symbolic``.
"""
