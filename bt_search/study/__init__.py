"""The study: many episodes on many heaps, and what they add up to.

- ``datasets``: heap datasets (generate, save, load; the file format);
- ``results``: the ``results.jsonl`` file of a bench (read, repair, resume keys);
- ``bench``: every tree on every heap, in parallel worker processes, resumable;
- ``report``: the paper's tables and figures from the results;
- ``compare``: two trees heap by heap on the same heaps (paired tests);
- ``workers``: the environment of worker processes.
"""
