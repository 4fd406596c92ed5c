"""Package data: the ParaView state template of the column collapse (``collapse.pvsm.template``).

Filled in by :func:`femgran.io.write_collapse_state`; ``build_collapse_pvsm.py`` (a pvpython
script, not imported by femgran) rebuilds it.
"""
