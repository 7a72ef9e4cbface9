"""The analysis stages: SOCS -> projected equations -> structure -> equations of motion.

- ``variational``: the variations eliminated on ker C_V (eq. glde);
- ``structure`` with ``signature_matrix``: Pryce's Sigma-method, verdicts;
- ``reduction``: index reduction, elimination, A(y) z = b(y); ``dead_points``: a
  linkage's singular locus as the dependence of its constraint rows;
- ``block_solve``: the block-triangular plan of A z = b;
- ``thermodynamics``: Legendre, consistency, energy balance, Second Law.

May import: ``socs_compiler.diagnostics``, ``socs_compiler.symbolic``,
``socs_compiler.frontend``.
"""
