"""The YAML tree language: from a tree file to a py_trees tree, and back to words.

One concept a module, from the bottom up:

- ``args``: :class:`Arg` declarations of arguments, their coercion and validation, types
  and values in words (``type_label``, ``show_value``);
- ``registry``: every leaf type by name, the standard leaves and the plugins (entry point
  group ``bt_search.leaves``, a tree file's ``imports:``);
- ``nodes``: the node-type table (composites, decorators, ``subtree``), the one
  declaration of each that the loader, the renderer and the reference listing read;
- ``leaf``: the :class:`Leaf` base class of every leaf;
- ``yaml_reader``: composed YAML nodes with their places;
- ``params``: a tree's params, ``$p`` references and ``--set`` overrides;
- ``build``: behaviours from YAML nodes;
- ``loader``: a tree file's top level and its subtrees (``load_tree``);
- ``reference``: the ``bt-search leaves`` listing; ``render``: ASCII and Graphviz DOT.

This room imports nothing else of bt_search but ``bt_search.errors``.
"""
