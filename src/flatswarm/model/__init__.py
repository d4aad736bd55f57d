"""The model: subsystems in pure-feedback form, their coupling, and the joint network.

Theorem 2's recursion (the flat map), the coupling graph's k-hop and information sets, and the
checks a network runs at construction live here. Nothing in this layer knows a controller, a
simulator or a vehicle; the public names are re-exported from ``flatswarm``.
"""
