# Defaults of every parameter of the method (SPEC.md sections 2 and 6).
# A scenario overrides any of them under its `params:` key (comm_radius_m at
# its top level). Units: metres, seconds. The values below reproduce the
# paper's Tables 8 and 11 from its own path estimates with no special case;
# `uav-replan plan` and the tests use them as they are.

# Communication radius R (SPEC section 3): two UAVs talk directly when their
# distance is at most R. Scenarios normally set their own.
comm_radius_m: 600

# Objective (5)-(7): R_j = w1 * value_j * Re_j - w2 * sum_i C_ij.
# C_ij (9) is normalised by L_max(i) so it lies in [0, c1] plus threat terms;
# w2 = 10 makes a full-length detour cost a tenth of an urgent task's value.
w1: 1.0
w2: 10.0

# Cost (9): c1 weighs path length, c2 each threat term exp(-d^2 / R_k^2).
c1: 1.0
c2: 1.0

# Corrected (8): p_i = 1 - exp(-lambda_sigma * U_re_i) is U_i's chance of
# completing a task; several UAVs on one task combine in parallel.
lambda_sigma: 1.0

# Reliability U_re per fault level (SPEC section 1). A serious fault leaves
# little chance of completing; healthy is the reference.
reliability:
  healthy: 1.0
  minor: 0.8
  moderate: 0.5
  serious: 0.2

# Task value per priority when a task gives none (the paper gives no values).
# Urgent is worth clearly more than general so that redundant UAVs go to
# higher priorities first (SPEC section 2, priority constraint).
value:
  urgent: 100
  important: 80
  general: 40

# Retention bonus (an addition to the paper, SPEC section 2): added once per
# UAV that keeps its original task. Such a UAV needs no new path, no upload and
# no risk of a half-written mission, so a swap must gain more than this to be
# worth it. 5 is 5 % of an urgent task's value: small enough that coverage and
# reliability still decide, large enough that near-ties keep the old plan, as
# the paper's tables do.
retention_bonus: 5.0

# Benefit adjustment (12) of the dynamic-benefit auction. alpha_up raises the
# benefit of a task nobody bid on, alpha_down lowers one with several bidders;
# higher priorities rise faster and fall slower.
alpha_up:
  urgent: 0.6
  important: 0.45
  general: 0.3
alpha_down:
  urgent: 0.1
  important: 0.2
  general: 0.3
# Ceiling of the adjusted benefit b_j (above every task value).
b_max: 200.0
# Minimum bid increment of the auctions.
epsilon: 0.5
# Safety cap on auction rounds. An auction that has not converged by then hands
# its last bids to the repair step (reported as converged: false).
max_rounds: 2000

# Remaining range of a healthy UAV. The paper does not give it; its Table 7
# needs at least 1776 m, and 3000 m exceeds every estimate in Tables 7 and 10.
healthy_range_m: 3000.0

# What flies (SPEC 6.4). "optimal": the exact optimum of the objective, which
# every member of a subsystem computes from the same inputs (a MILP solved by
# HiGHS, certified). "paper": the paper's auctions (6.1 many-to-one, 6.2
# one-to-one) as published, which reproduce its Tables 8 and 11. Both are
# computed and reported by `uav-replan plan`; this chooses the one flown.
allocator: optimal
# Work limit of one exact solve, in branch-and-bound nodes (never a clock, so
# every machine stops at the same point). Subsystems of up to 30 UAVs need
# one node; when the limit is hit, the auction improved by local search
# flies if it is better than the solver's best, and the report says so.
exact_max_nodes: 100000

# Predicted time of the topology (SPEC section 3): t + t_d + delta, with t_d the
# expected replanning duration and delta a margin.
t_d_s: 2.0
delta_s: 1.0
