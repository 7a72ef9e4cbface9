"""The symbolic toolkit under every stage: jet coordinates, targeted algebra, cell shapes.

- ``jet``: t, q, q', q'', ... as plain sympy symbols and the total derivative D.
- ``algebra``: targeted cancel/factor/solve, never a blanket ``simplify()``.
- ``cell_shapes``: work done once per shape of repeated cells (a chain of N
  cells pays for about one).
- ``derivatives``: the partial derivatives of every Jacobian, by SymEngine
  (sympy where it cannot stand in).

May import: ``socs_compiler.diagnostics`` only (and sympy, symengine).
"""
