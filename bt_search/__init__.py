"""bt_search: Mechanical Search policies as YAML behaviour trees over py_trees.

A search policy is a tree file (see ``bt_search.loader``); its leaves (``bt_search.leaf``)
perceive, rank objects, plan grasps and pushes and act on a backend (a simulated bin or a
real robot). ``bt-search`` is the command line.
"""

__version__ = "0.1.0"
