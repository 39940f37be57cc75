"""Running one episode: ticking a loaded tree against a backend.

- ``episode``: the runner (``run_episode``, ``EpisodeResult``) and its failure visitor;
- ``state``: what one episode remembers between ticks (``EpisodeState``, ``StepRecord``);
- ``planning``: the grasp and push planning service the leaves share (``GraspPlanner``);
- ``supervisor``: the choice service of ``human_select`` (``Supervisor``, a scripted and
  a terminal one).

This room imports the language below it, never the leaves, the study, watch or the CLI.
"""
