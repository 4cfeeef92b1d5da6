"""The comparison baselines by name (`evaluation.baselines.baseline_views` builds them) and how they are
flown, in a module of their own so the asset definitions and the report name them without importing the
baseline builders (open3d, numba)."""

from semplan_ops.core.params import RouteParams

BASELINE_KINDS = ("geometric", "oblique")
#: How the baselines are flown: the paper's vehicle and route settings (RouteParams defaults) whatever
#: the site's [route] says, with a smaller ant colony (5 ants, stop after 10 iterations without a better
#: tour, against 20 / 50). Every ant's tour still gets the local search and the best tour the kick
#: polish, which set the quality: on the demo's geometric baseline (1,116 nodes) seeds 0-2 give tours
#: of 184.4-185.0 Wh against 184.7-185.2 Wh with the default colony, for a tenth of the solver time.
BASELINE_ROUTE = RouteParams(aco_ants=5, aco_stall_iterations=10)
