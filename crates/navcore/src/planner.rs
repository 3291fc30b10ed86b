//! Greedy and L-level look-ahead decisions (paper, sections III–IV), searched exactly by branch and bound,
//! beside the plain exhaustive search that defines what "exact" means.
//!
//! Both searches walk the same tree: a node is a state S_t, its children are the decision set Ã(S_t)
//! (the turns that keep every AUV within [Dmin, Dmax], or else the single turn that violates that least),
//! and a path of depth L + 1 (cut off at the end of the mission) costs the sum of Σ_j (ε² + ε̄²) over its
//! steps. A node's value is the cheapest path below it, computed bottom-up as `cost + min(child values)`
//! by both searches, so that the values they compare are the same floating-point numbers. The decision
//! is the root child of least value; children within [`TIE_RELATIVE`] of it are tied, and the lowest
//! turn angle (the hardest clockwise turn) among them wins.
//!
//! [`Planner`] prunes a subtree when the cost of reaching it plus an admissible lower bound on the rest
//! ([`Scenario::future_cost_lower_bound`]) exceeds the best value found so far, searches cheap children
//! first, and starts along the principal variation of the previous decision, whose value is then a tight
//! first bound. A subtree's value is only pruned when it cannot be the best or tied for the best, so it
//! chooses exactly what [`decide_exhaustive`] chooses; the property tests hold it to that.

use std::fmt;
use std::str::FromStr;

use crate::beacon::BeaconState;
use crate::ellipse::ErrorEllipse;
use crate::scenario::Scenario;

/// Root decisions whose values are within this fraction of the best value are tied.
pub const TIE_RELATIVE: f64 = 1e-9;

/// Pruning compares sums accumulated top-down with values accumulated bottom-up, which may differ in the
/// last bits; a subtree is pruned only when its bound exceeds the limit by more than this fraction.
const PRUNE_SLACK_RELATIVE: f64 = 1e-10;

/// How far the planner looks ahead.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Strategy {
    /// Minimise the cost of the next step only (L = 0).
    Greedy,
    /// LA-L: minimise the next step's cost plus the best L further steps.
    LookAhead(u32),
}

impl Strategy {
    /// L, the number of steps looked at beyond the next one.
    pub fn look_ahead(&self) -> u32 {
        match *self {
            Strategy::Greedy => 0,
            Strategy::LookAhead(l) => l,
        }
    }

    /// The depth of the search tree, L + 1.
    pub fn depth(&self) -> usize {
        self.look_ahead() as usize + 1
    }
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.look_ahead() {
            0 => f.write_str("greedy"),
            l => write!(f, "la{l}"),
        }
    }
}

/// A strategy name that is neither `greedy` nor `laL`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown strategy `{0}`: expected \"greedy\" or \"laL\" with L a whole number (e.g. \"la4\")"
)]
pub struct StrategyParseError(pub String);

impl FromStr for Strategy {
    type Err = StrategyParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "greedy" {
            return Ok(Strategy::Greedy);
        }
        match s.strip_prefix("la").map(str::parse::<u32>) {
            Some(Ok(0)) => Ok(Strategy::Greedy),
            Some(Ok(l)) if l <= MAX_LOOK_AHEAD => Ok(Strategy::LookAhead(l)),
            _ => Err(StrategyParseError(s.to_owned())),
        }
    }
}

/// The deepest look-ahead accepted from text: A^(L+1) grows too fast for more to be useful.
pub const MAX_LOOK_AHEAD: u32 = 16;

/// One decision of the beacon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// Index of the chosen turn in the scenario's [`crate::beacon::TurnSet`].
    pub turn_index: usize,
    /// The chosen turn δ (rad).
    pub turn_rad: f64,
    /// The chosen decision's value: its cost plus the best continuation's (m²).
    pub value_m2: f64,
    /// Whether the chosen turn satisfies the range constraint (false for the least-violation fallback).
    pub feasible: bool,
}

/// The children of one node of the search tree: every turn's next state, and the decision set.
#[derive(Clone, Debug)]
struct Children {
    n_auvs: usize,
    beacons: Vec<BeaconState>,
    /// Child i's ellipses are `ellipses[i * n_auvs..(i + 1) * n_auvs]`; likewise `ranges_m`.
    ellipses: Vec<ErrorEllipse>,
    ranges_m: Vec<f64>,
    costs_m2: Vec<f64>,
    /// Ã(S): the turns that satisfy the constraint, ascending; or the one that violates it least.
    allowed: Vec<usize>,
    /// Whether `allowed` satisfies the constraint (false when it holds the fallback).
    feasible: bool,
    /// `allowed` in the order the branch and bound visits it.
    order: Vec<usize>,
    /// The best path below this node found by the last search of it, as turn indices.
    pv: Vec<usize>,
}

impl Children {
    fn new(scenario: &Scenario, depth: usize) -> Self {
        let a = scenario.turns().len();
        let n = scenario.n_auvs();
        let start = BeaconState::new(Default::default(), 0.0);
        Self {
            n_auvs: n,
            beacons: vec![start; a],
            ellipses: vec![ErrorEllipse::circle(0.0); a * n],
            ranges_m: vec![0.0; a * n],
            costs_m2: vec![0.0; a],
            allowed: Vec::with_capacity(a),
            feasible: true,
            order: Vec::with_capacity(a),
            pv: vec![0; depth],
        }
    }

    /// Computes every child of the node (`beacon`, `ellipses`) at step `t`, and the decision set.
    fn expand(
        &mut self,
        scenario: &Scenario,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
    ) {
        let n = self.n_auvs;
        self.allowed.clear();
        let mut least = (f64::INFINITY, 0);
        for (i, turn) in scenario.turns().turns().iter().enumerate() {
            let child = &mut self.ellipses[i * n..(i + 1) * n];
            child.copy_from_slice(ellipses);
            let (next, cost, violation) = scenario.transition(
                t,
                beacon,
                turn,
                child,
                &mut self.ranges_m[i * n..(i + 1) * n],
            );
            self.beacons[i] = next;
            self.costs_m2[i] = cost;
            if violation == 0.0 {
                self.allowed.push(i);
            } else if violation < least.0 {
                least = (violation, i);
            }
        }
        self.feasible = !self.allowed.is_empty();
        if !self.feasible {
            self.allowed.push(least.1);
        }
    }

    fn ellipses_of(&self, i: usize) -> &[ErrorEllipse] {
        &self.ellipses[i * self.n_auvs..(i + 1) * self.n_auvs]
    }

    fn ranges_of(&self, i: usize) -> &[f64] {
        &self.ranges_m[i * self.n_auvs..(i + 1) * self.n_auvs]
    }

    /// The allowed child of least cost (the lowest turn among equals).
    fn cheapest(&self) -> (usize, f64) {
        let mut best = (self.allowed[0], self.costs_m2[self.allowed[0]]);
        for &i in &self.allowed[1..] {
            if self.costs_m2[i] < best.1 {
                best = (i, self.costs_m2[i]);
            }
        }
        best
    }

    /// Fills `order`: `first` (the principal variation's turn, when allowed) and then by ascending cost.
    fn order_for_search(&mut self, first: Option<usize>) {
        self.order.clear();
        self.order.extend_from_slice(&self.allowed);
        let costs = &self.costs_m2;
        // Stable, so equal costs keep ascending turn order; A is small.
        self.order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]));
        if let Some(pos) = first.and_then(|f| self.order.iter().position(|&i| i == f)) {
            self.order[..=pos].rotate_right(1);
        }
    }

    fn decision(&self, scenario: &Scenario, (turn_index, value_m2): (usize, f64)) -> Decision {
        Decision {
            turn_index,
            turn_rad: scenario.turns().turns()[turn_index].angle_rad,
            value_m2,
            feasible: self.feasible,
        }
    }
}

/// The tie rule: among `(turn index, value)` in ascending turn order, the first within
/// [`TIE_RELATIVE`] of the least value.
fn choose(values: &[(usize, f64)]) -> (usize, f64) {
    let best = values.iter().map(|v| v.1).fold(f64::INFINITY, f64::min);
    let limit = best + TIE_RELATIVE * best.abs();
    *values
        .iter()
        .find(|v| v.1 <= limit)
        .expect("a decision set is never empty")
}

/// Whether a path whose cost is at least `lower` can be ignored against `limit`.
#[inline]
fn exceeds(lower: f64, limit: f64) -> bool {
    lower > limit + PRUNE_SLACK_RELATIVE * limit.abs()
}

/// The depth of the tree for a decision at step `t`: L + 1, cut off at the end of the mission.
fn depth_at(scenario: &Scenario, strategy: Strategy, t: usize) -> usize {
    assert!(
        t < scenario.steps(),
        "no decision to make at step {t} of a {}-step mission",
        scenario.steps()
    );
    strategy.depth().min(scenario.steps() - t)
}

/// The reference search: every path of the tree, no pruning. O(A^(L+1)) per decision.
pub fn decide_exhaustive(
    scenario: &Scenario,
    strategy: Strategy,
    t: usize,
    beacon: &BeaconState,
    ellipses: &[ErrorEllipse],
) -> Decision {
    let depth = depth_at(scenario, strategy, t);
    let mut root = Children::new(scenario, 0);
    root.expand(scenario, t, beacon, ellipses);
    let values: Vec<(usize, f64)> = root
        .allowed
        .iter()
        .map(|&i| {
            let rest = exhaustive_value(
                scenario,
                t + 1,
                depth - 1,
                &root.beacons[i],
                root.ellipses_of(i),
            );
            (i, root.costs_m2[i] + rest)
        })
        .collect();
    root.decision(scenario, choose(&values))
}

/// The least cost of the `remaining` steps below the node at step `t`, by visiting every path.
fn exhaustive_value(
    scenario: &Scenario,
    t: usize,
    remaining: usize,
    beacon: &BeaconState,
    ellipses: &[ErrorEllipse],
) -> f64 {
    if remaining == 0 {
        return 0.0;
    }
    let mut node = Children::new(scenario, 0);
    node.expand(scenario, t, beacon, ellipses);
    node.allowed
        .iter()
        .map(|&i| {
            node.costs_m2[i]
                + exhaustive_value(
                    scenario,
                    t + 1,
                    remaining - 1,
                    &node.beacons[i],
                    node.ellipses_of(i),
                )
        })
        .fold(f64::INFINITY, f64::min)
}

/// The exact branch-and-bound planner. It keeps its scratch space and the principal variation of its
/// last decision between calls, so a mission's decisions allocate nothing and each starts from a good
/// bound; call [`Planner::decide`] once per step.
#[derive(Clone, Debug)]
pub struct Planner {
    strategy: Strategy,
    /// `levels[k]` holds the children of the node being searched at depth k.
    levels: Vec<Children>,
    /// The root children whose values were computed exactly, as (turn index, value).
    root_values: Vec<(usize, f64)>,
    /// For each root child, the best path below it found by the last search.
    root_pvs: Vec<Vec<usize>>,
    /// The best continuation of the last decision: a guess at the start of the next best path.
    pv: Vec<usize>,
    /// Nodes expanded since the planner was made, for benchmarks and tuning.
    nodes_expanded: u64,
}

impl Planner {
    /// A planner for decisions in `scenario` (or any scenario with the same A and N).
    pub fn new(scenario: &Scenario, strategy: Strategy) -> Self {
        let depth = strategy.depth();
        Self {
            strategy,
            levels: (0..depth)
                .map(|k| Children::new(scenario, depth - k))
                .collect(),
            root_values: Vec::with_capacity(scenario.turns().len()),
            root_pvs: vec![Vec::with_capacity(depth); scenario.turns().len()],
            pv: Vec::new(),
            nodes_expanded: 0,
        }
    }

    /// The strategy this planner searches with.
    pub fn strategy(&self) -> Strategy {
        self.strategy
    }

    /// Nodes expanded (children computed) since the planner was made.
    pub fn nodes_expanded(&self) -> u64 {
        self.nodes_expanded
    }

    /// The decision at step `t` (0 ≤ t < T) from the beacon state `beacon` and the AUVs' `ellipses`:
    /// the same as [`decide_exhaustive`] returns.
    pub fn decide(
        &mut self,
        scenario: &Scenario,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
    ) -> Decision {
        let depth = depth_at(scenario, self.strategy, t);
        let (root, rest) = self
            .levels
            .split_first_mut()
            .expect("depth is at least one");
        root.expand(scenario, t, beacon, ellipses);
        self.nodes_expanded += 1;
        if depth == 1 {
            let values: Vec<(usize, f64)> = root
                .allowed
                .iter()
                .map(|&i| (i, root.costs_m2[i]))
                .collect();
            self.pv.clear();
            return root.decision(scenario, choose(&values));
        }
        root.order_for_search(self.pv.first().copied());
        self.root_values.clear();
        let mut best = f64::INFINITY;
        for k in 0..root.order.len() {
            let i = root.order[k];
            let cost = root.costs_m2[i];
            // Every child within the tie tolerance of the best must be valued exactly.
            let limit = best + TIE_RELATIVE * best.abs();
            let lower = cost
                + scenario.future_cost_lower_bound(
                    t + 1,
                    depth - 1,
                    root.ellipses_of(i),
                    root.ranges_of(i),
                );
            if exceeds(lower, limit) {
                continue;
            }
            let pv = match self.pv.split_first() {
                Some((&first, tail)) if first == i => tail,
                _ => &[],
            };
            let value = cost
                + search(
                    scenario,
                    rest,
                    Node {
                        t: t + 1,
                        beacon: &root.beacons[i],
                        ellipses: root.ellipses_of(i),
                    },
                    depth - 1,
                    cost,
                    limit,
                    pv,
                    &mut self.nodes_expanded,
                );
            if value <= limit {
                self.root_values.push((i, value));
                self.root_pvs[i].clear();
                self.root_pvs[i].extend_from_slice(&rest[0].pv[..depth - 1]);
            }
            best = best.min(value);
        }
        self.root_values.sort_by_key(|v| v.0);
        let chosen = choose(&self.root_values);
        std::mem::swap(&mut self.pv, &mut self.root_pvs[chosen.0]);
        root.decision(scenario, chosen)
    }
}

/// A node of the tree, borrowed from its parent's [`Children`].
struct Node<'a> {
    t: usize,
    beacon: &'a BeaconState,
    ellipses: &'a [ErrorEllipse],
}

/// The least cost of the `remaining` (≥ 1) steps below `node`, reached at cost `reached` from the root.
/// Exact, bit for bit as [`exhaustive_value`] computes it, whenever `reached` plus it is within `limit`;
/// otherwise some value no smaller than the exact one. Writes the best path found to `levels[0].pv`.
#[allow(clippy::too_many_arguments)]
fn search(
    scenario: &Scenario,
    levels: &mut [Children],
    node: Node<'_>,
    remaining: usize,
    reached: f64,
    limit: f64,
    pv: &[usize],
    nodes_expanded: &mut u64,
) -> f64 {
    let (here, below) = levels
        .split_first_mut()
        .expect("one level per remaining step");
    here.expand(scenario, node.t, node.beacon, node.ellipses);
    *nodes_expanded += 1;
    if remaining == 1 {
        let (i, cost) = here.cheapest();
        here.pv[0] = i;
        return cost;
    }
    here.order_for_search(pv.first().copied());
    let mut best = f64::INFINITY;
    for k in 0..here.order.len() {
        let i = here.order[k];
        let cost = here.costs_m2[i];
        let reached_child = reached + cost;
        let limit = limit.min(reached + best);
        let lower = reached_child
            + scenario.future_cost_lower_bound(
                node.t + 1,
                remaining - 1,
                here.ellipses_of(i),
                here.ranges_of(i),
            );
        if exceeds(lower, limit) {
            continue;
        }
        let child_pv = match pv.split_first() {
            Some((&first, tail)) if first == i => tail,
            _ => &[],
        };
        let value = cost
            + search(
                scenario,
                below,
                Node {
                    t: node.t + 1,
                    beacon: &here.beacons[i],
                    ellipses: here.ellipses_of(i),
                },
                remaining - 1,
                reached_child,
                limit,
                child_pv,
                nodes_expanded,
            );
        if value < best {
            best = value;
            here.pv[0] = i;
            here.pv[1..remaining].copy_from_slice(&below[0].pv[..remaining - 1]);
        }
    }
    best
}
