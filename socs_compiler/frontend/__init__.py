"""The front end: spec text -> syntax tree -> families unrolled -> the SOCS model.

- ``syntax``: lexer, Pratt parser, syntax tree (stage ``parse``);
- ``families``: indexed families unrolled (stage ``families``);
- ``model``: the SOCS IR and its builder (stage ``model``);
- ``thermodynamic_form``: triples built from subsystems, forces and heat flows;
- ``spec_text``: a SOCS printed back as a hand-written spec (``socs check --expand``).

May import: ``socs_compiler.diagnostics``, ``socs_compiler.symbolic``.
"""
