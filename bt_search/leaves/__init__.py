"""The standard leaves (DESIGN.md, "Standard leaves"), registered by importing this package.

Blackboard keys (the only way leaves talk to each other):

=============  =====================================  ===================================
key            value                                  written by
=============  =====================================  ===================================
episode        bt_search.run.state.EpisodeState       the episode runner
observation    primitives.types.Observation           observe
masks          tuple[ObjectMask, ...] (visible ones)  segment, recognize_target
target_id      int | None                             recognize_target
priority       tuple[int, ...] object ids             rank_objects
action         Action | None                          plan_grasp, plan_push, human_select
result         backends.base.ActionResult | None      execute
occupancy      bt_search.run.perception.Occupancy-    predict_occupancy (absent until it
               Estimate (the target's predicted       runs: a stale one names an earlier
               amodal silhouette, one look)           ``observation``)
=============  =====================================  ===================================
"""

from bt_search.leaves import (
    conditions,
    execution,
    grasping,
    human,
    occupancy,
    perception,
    pushing,
    ranking,
    selector,
)

__all__ = [
    "conditions",
    "execution",
    "grasping",
    "human",
    "occupancy",
    "perception",
    "pushing",
    "ranking",
    "selector",
]
