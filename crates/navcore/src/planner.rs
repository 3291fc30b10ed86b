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
//! (`Scenario::future_cost_lower_bound`) exceeds the best value found so far, searches cheap children
//! first, and starts along the principal variation of the previous decision, whose value is then a tight
//! first bound. A subtree's value is only pruned when it cannot be the best or tied for the best, so it
//! chooses exactly what [`decide_exhaustive`] chooses; the property tests hold it to that.

use std::cell::UnsafeCell;
use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering};

use crate::beacon::BeaconState;
use crate::crew::Crew;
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
    /// The step the children are at (one after their parent's).
    t: usize,
    beacons: Vec<BeaconState>,
    /// Child i's ellipses are `ellipses[i * n_auvs..(i + 1) * n_auvs]`; likewise its squared ranges.
    ellipses: Vec<ErrorEllipse>,
    range_sq_m2: Vec<f64>,
    costs_m2: Vec<f64>,
    /// Child i's lower bound on the cost of the steps below it (when searched).
    lower_m2: Vec<f64>,
    violations_m: Vec<f64>,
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
            t: 0,
            beacons: vec![start; a],
            ellipses: vec![ErrorEllipse::circle(0.0); a * n],
            range_sq_m2: vec![0.0; a * n],
            costs_m2: vec![0.0; a],
            lower_m2: vec![0.0; a],
            violations_m: vec![0.0; a],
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
        self.t = t + 1;
        self.allowed.clear();
        let plain = scenario.is_plain_paper();
        let children = scenario
            .turns()
            .turns()
            .iter()
            .zip(self.ellipses.chunks_exact_mut(n))
            .zip(self.range_sq_m2.chunks_exact_mut(n))
            .zip(&mut self.beacons)
            .zip(&mut self.costs_m2)
            .zip(&mut self.violations_m)
            .enumerate();
        for (i, (((((turn, to), range_sq), next), cost), violation)) in children {
            let child = transition(scenario, plain, t, beacon, turn, ellipses, to, range_sq);
            (*next, *cost, *violation) = child;
            if child.2 == 0.0 {
                self.allowed.push(i);
            }
        }
        self.feasible = !self.allowed.is_empty();
        if !self.feasible {
            // The least violation, with the same tie rule as values.
            let least = self
                .violations_m
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            let limit = least + TIE_RELATIVE * least;
            let i = self
                .violations_m
                .iter()
                .position(|&v| v <= limit)
                .expect("A ≥ 1");
            self.allowed.push(i);
        }
    }

    /// Computes child `i` of the node (`beacon`, `ellipses`) at step `t` alone, as
    /// [`Self::expand`] would, and whether it satisfies the constraint: then it is in the decision
    /// set whatever the other children are. Leaves `allowed` as it was.
    fn expand_one(
        &mut self,
        scenario: &Scenario,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
        i: usize,
    ) -> bool {
        let n = self.n_auvs;
        self.t = t + 1;
        let turn = &scenario.turns().turns()[i];
        let to = &mut self.ellipses[i * n..(i + 1) * n];
        let range_sq = &mut self.range_sq_m2[i * n..(i + 1) * n];
        let plain = scenario.is_plain_paper();
        let child = transition(scenario, plain, t, beacon, turn, ellipses, to, range_sq);
        (self.beacons[i], self.costs_m2[i], self.violations_m[i]) = child;
        child.2 == 0.0
    }

    /// Child `i`'s value as a leaf: its cost plus the scenario's cost-to-go from it.
    #[inline]
    fn leaf_value(&self, scenario: &Scenario, i: usize) -> f64 {
        if scenario.has_cost_to_go() {
            self.costs_m2[i] + scenario.cost_to_go(self.t, &self.beacons[i], self.ellipses_of(i))
        } else {
            self.costs_m2[i]
        }
    }

    /// Child `i` as a node to search.
    fn child(&self, i: usize) -> Node<'_> {
        Node {
            t: self.t,
            beacon: &self.beacons[i],
            ellipses: self.ellipses_of(i),
        }
    }

    fn ellipses_of(&self, i: usize) -> &[ErrorEllipse] {
        &self.ellipses[i * self.n_auvs..(i + 1) * self.n_auvs]
    }

    fn range_sq_of(&self, i: usize) -> &[f64] {
        &self.range_sq_m2[i * self.n_auvs..(i + 1) * self.n_auvs]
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
        // A stable insertion sort (A is small), so equal costs keep ascending turn order.
        let order = &mut self.order;
        for k in 1..order.len() {
            let i = order[k];
            let mut at = k;
            while at > 0 && costs[order[at - 1]] > costs[i] {
                order[at] = order[at - 1];
                at -= 1;
            }
            order[at] = i;
        }
        if let Some(pos) = first.and_then(|f| self.order.iter().position(|&i| i == f)) {
            self.order[..=pos].rotate_right(1);
        }
    }

    /// After [`Self::expand`] of a node with `remaining` ≥ 2 steps below it: orders the children for
    /// search (`first`, the principal variation's turn, ahead) and bounds the `remaining − 1` steps
    /// below each into `lower_m2`.
    fn order_and_bound(&mut self, scenario: &Scenario, remaining: usize, first: Option<usize>) {
        self.order_for_search(first);
        if scenario.has_children_lower_bounds() {
            // Every child's bound in one loop, before any is searched: the bounds are chains of
            // divisions and square roots, which overlap when computed side by side.
            scenario.children_lower_bounds(
                self.t,
                remaining - 1,
                &self.beacons,
                &self.ellipses,
                &self.range_sq_m2,
                &mut self.lower_m2,
            );
        } else {
            for k in 0..self.allowed.len() {
                let i = self.allowed[k];
                self.lower_m2[i] = scenario.future_cost_lower_bound(
                    self.t,
                    remaining - 1,
                    &self.beacons[i],
                    self.ellipses_of(i),
                    self.range_sq_of(i),
                );
            }
        }
    }

    /// Whether child `i`, reached at cost `reached_child` from the root, can be left unsearched
    /// against `limit`, by the bound of [`Self::order_and_bound`].
    #[inline]
    fn prunes(&self, i: usize, reached_child: f64, limit: f64) -> bool {
        exceeds(reached_child + self.lower_m2[i], limit)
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

/// A child's state, cost and violation: [`Scenario::transition_plain`] when `plain` (the scenario
/// [`Scenario::is_plain_paper`]), else [`Scenario::transition`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn transition(
    scenario: &Scenario,
    plain: bool,
    t: usize,
    beacon: &BeaconState,
    turn: &crate::beacon::Turn,
    from: &[ErrorEllipse],
    to: &mut [ErrorEllipse],
    range_sq_m2: &mut [f64],
) -> (BeaconState, f64, f64) {
    if plain {
        scenario.transition_plain(t, beacon, turn, from, to, range_sq_m2)
    } else {
        scenario.transition(t, beacon, turn, from, to, range_sq_m2)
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
        return scenario.cost_to_go(t, beacon, ellipses);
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
/// last decision between calls, so that each decision starts from a good bound; call
/// [`Planner::decide`] once per step. Large trees are split across threads at their second level.
#[derive(Clone, Debug)]
pub struct Planner {
    strategy: Strategy,
    /// The children of the root.
    root: Children,
    /// One search's scratch space per thread; `workers[0]` also serves sequential searches.
    workers: Vec<Worker>,
    /// The threads besides the caller's that search with `workers[1..]`.
    crew: Crew,
    /// `firsts[i]`: the children of root child i, when a decision's tree is split at its second
    /// level.
    firsts: Vec<RootChild>,
    /// Scratch for [`Planner::decide`]: each root child's least continuation found, by turn index.
    best: Vec<Option<Found>>,
    /// Scratch for [`Planner::decide`]: the root children's values, in ascending turn order.
    values: Vec<(usize, f64)>,
    /// The best continuation of the last decision: a guess at the start of the next best path.
    pv: Vec<usize>,
    /// Nodes expanded since the planner was made, for benchmarks and tuning.
    nodes_expanded: u64,
}

/// The least continuation a decision's jobs found below one root child.
#[derive(Clone, Copy, Debug)]
struct Found {
    /// Its cost.
    rest: f64,
    /// The job that found it.
    job: usize,
    /// The worker that searched the job, and where in its `paths` the continuation begins.
    worker: usize,
    at: usize,
}

/// The scratch space of one search thread, aligned so that no two workers share a cache line
/// (adjacent ones could: each thread's writes to its own fields would evict what the other reads).
#[derive(Clone, Debug)]
#[repr(align(128))]
struct Worker {
    /// `levels[k]` holds the children of the node being searched at depth k + 1 below a job's node.
    levels: Vec<Children>,
    /// What this worker found: for each job k ([`Jobs`]) that it searched to the end, (k, the least
    /// cost it found below the job's root child, where in `paths` the path of that cost begins).
    found: Vec<(usize, f64, usize)>,
    /// The paths of `found`, below their root child, each `depth − 1` turns long, end to end (so
    /// that a decision allocates nothing once the vectors have grown).
    paths: Vec<usize>,
    /// Nodes this worker expanded, added at the end of each decision's jobs.
    nodes_expanded: u64,
}

/// Trees with fewer leaves times AUVs than this are searched on one thread: sharing them costs more
/// than it saves. Measured on two threads, whole missions (2026-12-22): two AUVs LA-3 A = 5 (1250)
/// 1.2× faster split, LA-4 A = 3 (486) no faster; one AUV LA-6 A = 3 (2187) 1.1× faster, LA-3 A =
/// 5 (625) no faster, LA-4 A = 3 (243) 1.5× slower; LA-2 A = 5 (two AUVs, 250) 1.9× slower.
const PARALLEL_MIN_LEAF_AUVS: f64 = 1000.0;

impl Planner {
    /// A planner for decisions in `scenario` (or any scenario with the same A and N), using as many
    /// threads as the rayon pool it is made in has (its helpers are tasks of the pool it decides
    /// in, which start only when a pool thread looks for work: see `crew`).
    pub fn new(scenario: &Scenario, strategy: Strategy) -> Self {
        Self::with_threads(scenario, strategy, rayon::current_num_threads())
    }

    /// A planner that splits large trees across at most `threads` threads (1: never).
    pub fn with_threads(scenario: &Scenario, strategy: Strategy, threads: usize) -> Self {
        let depth = strategy.depth();
        let a = scenario.turns().len();
        let threads = threads.clamp(1, a * a);
        let worker = Worker {
            levels: (1..depth)
                .map(|k| Children::new(scenario, depth - k))
                .collect(),
            found: Vec::with_capacity(a * a),
            paths: Vec::with_capacity(a * a * depth),
            nodes_expanded: 0,
        };
        Self {
            strategy,
            root: Children::new(scenario, depth),
            workers: vec![worker; threads],
            crew: Crew::new(threads - 1),
            firsts: (0..a)
                .map(|_| RootChild::new(Children::new(scenario, depth.saturating_sub(1))))
                .collect(),
            best: Vec::with_capacity(a),
            values: Vec::with_capacity(a),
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
        self.nodes_expanded + self.workers.iter().map(|w| w.nodes_expanded).sum::<u64>()
    }

    /// The decision at step `t` (0 ≤ t < T) from the beacon state `beacon` and the AUVs' `ellipses`:
    /// the same as [`decide_exhaustive`] returns.
    ///
    /// Trees of three levels or more that are searched on several threads are split at their second
    /// level: the first jobs expand one root child each, for all the workers to read, and then
    /// each child of a root child is one job (on one thread, each root child is one job; trees
    /// with fewer than 1000 leaves times AUVs stay on one thread). The other threads are the
    /// planner's helpers, which stay awake between decisions that come one after the other. A job
    /// lowers the shared least value to the value of each path it finds, so that jobs on other
    /// threads prune against it. Root child i's value is then its cost plus the least that its jobs
    /// found, the same sum in the same order as a search of the whole subtree makes, and exact
    /// whenever it is within the tie tolerance of the best: every job's limit was at least that.
    pub fn decide(
        &mut self,
        scenario: &Scenario,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
    ) -> Decision {
        let depth = depth_at(scenario, self.strategy, t);
        let Self {
            root,
            workers,
            crew,
            firsts,
            pv,
            best,
            values,
            nodes_expanded,
            ..
        } = self;
        root.expand(scenario, t, beacon, ellipses);
        *nodes_expanded += 1;
        if depth == 1 {
            let values: Vec<(usize, f64)> = root
                .allowed
                .iter()
                .map(|&i| (i, root.leaf_value(scenario, i)))
                .collect();
            pv.clear();
            return root.decision(scenario, choose(&values));
        }
        root.order_and_bound(scenario, depth, pv.first().copied());

        // A first upper bound: the value of the path that follows the last principal variation.
        let first = pv
            .first()
            .copied()
            .filter(|i| root.allowed.contains(i))
            .unwrap_or(root.order[0]);
        let tail = pv.get(1..).unwrap_or(&[]);
        let incumbent = root.costs_m2[first]
            + rollout(
                scenario,
                &mut workers[0],
                root.child(first),
                depth - 1,
                tail,
            );

        let leaf_auvs = (root.allowed.len() as f64)
            * (scenario.turns().len() as f64).powi(depth as i32 - 1)
            * scenario.n_auvs() as f64;
        let parallel = workers.len() > 1 && leaf_auvs >= PARALLEL_MIN_LEAF_AUVS;
        // On one thread a root child is searched whole: pruned against the best value found when
        // its turn comes, most are never expanded.
        let width = if parallel && depth >= 3 {
            scenario.turns().len()
        } else {
            1
        };
        if width > 1 {
            firsts.iter_mut().for_each(RootChild::reset);
        }
        // Cleared here, not after the decision, so that a decision that panicked and was caught
        // leaves nothing behind for the next.
        for worker in workers.iter_mut() {
            worker.found.clear();
            worker.paths.clear();
        }
        let job = Jobs {
            scenario,
            root,
            firsts,
            width,
            depth,
            pv,
            next: CacheLine(AtomicUsize::new(0)),
            best: CacheLine(AtomicU64::new(incumbent.to_bits())),
        };
        if parallel {
            // The calling thread searches too, beside the crew's helpers that are awake.
            crew.run(workers, &|worker: &mut Worker| job.run(worker));
        } else {
            job.run(&mut workers[0]);
        }

        // Each root child's least continuation: the least its jobs found, the first job of equals
        // winning (as a search of the whole subtree takes them, in `search`).
        best.clear();
        best.resize(root.costs_m2.len(), None);
        for (w, worker) in workers.iter().enumerate() {
            for &(k, rest, at) in &worker.found {
                let i = root.order[k / width];
                match best[i] {
                    Some(b) if b.rest < rest || (b.rest == rest && b.job < k) => {}
                    _ => {
                        best[i] = Some(Found {
                            rest,
                            job: k,
                            worker: w,
                            at,
                        })
                    }
                }
            }
        }
        values.clear();
        values.extend(
            best.iter()
                .enumerate()
                .filter_map(|(i, b)| b.map(|b| (i, root.costs_m2[i] + b.rest))),
        );
        let chosen = choose(values);
        let path = best[chosen.0].expect("chosen from found");
        pv.clear();
        pv.extend_from_slice(&workers[path.worker].paths[path.at..path.at + depth - 1]);
        root.decision(scenario, chosen)
    }
}

/// A value alone in its cache line (128 bytes: two lines, for processors that fetch them in
/// pairs), so that the threads' updates of one shared atomic do not evict what they read nearby.
#[repr(align(128))]
struct CacheLine<T>(T);

/// The principal variation below root child `i`: the rest of `pv` if it starts with `i`.
fn pv_below(pv: &[usize], i: usize) -> &[usize] {
    match pv.split_first() {
        Some((&first, tail)) if first == i => tail,
        _ => &[],
    }
}

/// The searches of one decision, handed out to workers one at a time. Job k searches below root
/// child `root.order[k / width]`, whole when `width` is 1; otherwise (the tree split at its
/// second level, `width` = A) below that root child's (k mod A)-th child in search order, if it
/// has one.
struct Jobs<'a> {
    scenario: &'a Scenario,
    root: &'a Children,
    /// The root children's children, when the tree is split.
    firsts: &'a [RootChild],
    width: usize,
    depth: usize,
    pv: &'a [usize],
    /// The next job to search.
    next: CacheLine<AtomicUsize>,
    /// The least value of a path known so far, as f64 bits (values are non-negative, so their bit
    /// patterns order like the values and `fetch_min` works on them).
    best: CacheLine<AtomicU64>,
}

impl Jobs<'_> {
    fn run(&self, worker: &mut Worker) {
        let (scenario, root, depth) = (self.scenario, self.root, self.depth);
        // Counted on this thread's stack, not at every node in `worker`.
        let mut nodes_expanded = 0;
        // When the tree is split, the first jobs expand the root children, one each, for every
        // worker to read.
        let expansions = if self.width == 1 { 0 } else { root.order.len() };
        loop {
            let k = self.next.0.fetch_add(1, Ordering::Relaxed);
            let best = f64::from_bits(self.best.0.load(Ordering::Relaxed));
            // Every child within the tie tolerance of the best must be valued exactly.
            let limit = best + TIE_RELATIVE * best.abs();
            if k < expansions {
                let i = root.order[k];
                let expand = |here: &mut Children| {
                    if root.prunes(i, root.costs_m2[i], limit) {
                        return false;
                    }
                    let node = root.child(i);
                    here.expand(scenario, node.t, node.beacon, node.ellipses);
                    nodes_expanded += 1;
                    here.order_and_bound(
                        scenario,
                        depth - 1,
                        pv_below(self.pv, i).first().copied(),
                    );
                    true
                };
                // SAFETY: job k, and so root child i's expansion, is this worker's alone.
                unsafe { self.firsts[i].fill(expand) };
                continue;
            }
            let k = k - expansions;
            let Some(&i) = root.order.get(k / self.width) else {
                break;
            };
            let cost = root.costs_m2[i];
            if root.prunes(i, cost, limit) {
                continue;
            }
            let pv = pv_below(self.pv, i);
            let rest = if self.width == 1 {
                let rest = search(
                    scenario,
                    &mut worker.levels,
                    root.child(i),
                    depth - 1,
                    cost,
                    limit,
                    pv,
                    &mut nodes_expanded,
                );
                worker.found.push((k, rest, worker.paths.len()));
                worker
                    .paths
                    .extend_from_slice(&worker.levels[0].pv[..depth - 1]);
                rest
            } else {
                let Some(here) = self.firsts[i].wait() else {
                    continue;
                };
                let Some(&j) = here.order.get(k % self.width) else {
                    continue;
                };
                let reached = cost + here.costs_m2[j];
                if here.prunes(j, reached, limit) {
                    continue;
                }
                let rest = here.costs_m2[j]
                    + search(
                        scenario,
                        &mut worker.levels,
                        here.child(j),
                        depth - 2,
                        reached,
                        limit,
                        pv_below(pv, j),
                        &mut nodes_expanded,
                    );
                worker.found.push((k, rest, worker.paths.len()));
                worker.paths.push(j);
                worker
                    .paths
                    .extend_from_slice(&worker.levels[0].pv[..depth - 2]);
                rest
            };
            self.best
                .0
                .fetch_min((cost + rest).to_bits(), Ordering::Relaxed);
        }
        worker.nodes_expanded += nodes_expanded;
    }
}

/// A root child's children in a decision whose tree is split at its second level: expanded by the
/// worker that takes the root child's expansion job, then read by every worker that searches
/// below it.
struct RootChild {
    /// [`EMPTY`], [`READY`], [`PRUNED`] (pruned at the root, so not expanded) or [`FAILED`].
    state: AtomicU8,
    children: UnsafeCell<Children>,
}

const EMPTY: u8 = 0;
const READY: u8 = 1;
const PRUNED: u8 = 2;
const FAILED: u8 = 3;

// SAFETY: `children` is written only by the one `fill` of a decision, before `state` says READY
// (release), and read only after (acquire), until `reset`, which takes `&mut self`; and
// `Children` may be sent and shared (asserted below).
unsafe impl Sync for RootChild {}
const _: () = {
    const fn send_and_sync<T: Send + Sync>() {}
    send_and_sync::<Children>()
};

impl RootChild {
    fn new(children: Children) -> Self {
        Self {
            state: AtomicU8::new(EMPTY),
            children: UnsafeCell::new(children),
        }
    }

    /// Makes ready for the next decision.
    fn reset(&mut self) {
        *self.state.get_mut() = EMPTY;
    }

    /// Expands the children by `expand`, which returns false when the root child needs none.
    ///
    /// # Safety
    /// At most one call between two resets, and none by two threads at once.
    unsafe fn fill(&self, expand: impl FnOnce(&mut Children) -> bool) {
        /// Tells the waiting workers if `expand` panics, so that they do not wait for ever.
        struct Failed<'a>(&'a AtomicU8);
        impl Drop for Failed<'_> {
            fn drop(&mut self) {
                self.0.store(FAILED, Ordering::Release);
            }
        }
        let failed = Failed(&self.state);
        // SAFETY: no other thread reads the children before `state` says READY.
        let expanded = expand(unsafe { &mut *self.children.get() });
        std::mem::forget(failed);
        self.state
            .store(if expanded { READY } else { PRUNED }, Ordering::Release);
    }

    /// The children once expanded (the job that expands them has been taken), or `None` when
    /// the root child was pruned instead.
    fn wait(&self) -> Option<&Children> {
        loop {
            match self.state.load(Ordering::Acquire) {
                EMPTY => std::hint::spin_loop(),
                // SAFETY: expanded, and not written again until `reset`.
                READY => return Some(unsafe { &*self.children.get() }),
                PRUNED => return None,
                _ => panic!("a worker failed while expanding a root child"),
            }
        }
    }
}

/// A new root child with the same scratch space, not expanded.
impl Clone for RootChild {
    fn clone(&self) -> Self {
        // SAFETY: cloned only through `&Planner`, outside any decision, so nothing writes it.
        Self::new(unsafe { &*self.children.get() }.clone())
    }
}

impl fmt::Debug for RootChild {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RootChild")
            .field("state", &self.state.load(Ordering::Relaxed))
            .finish_non_exhaustive()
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
    if remaining == 1 && scenario.is_plain_paper() {
        // Only the cheapest child's cost matters: no child need be stored.
        *nodes_expanded += 1;
        let (i, cost) = scenario.least_transition_cost(
            node.t,
            node.beacon,
            node.ellipses,
            &mut here.violations_m,
        );
        here.pv[0] = i;
        return cost;
    }
    here.expand(scenario, node.t, node.beacon, node.ellipses);
    *nodes_expanded += 1;
    if remaining == 1 {
        if !scenario.has_cost_to_go() {
            let (i, cost) = here.cheapest();
            here.pv[0] = i;
            return cost;
        }
        // A leaf's value is its cost plus its cost-to-go (≥ 0): a child whose cost alone is no less
        // than the best value so far cannot be the least.
        here.order_for_search(None);
        let mut best = f64::INFINITY;
        for k in 0..here.order.len() {
            let i = here.order[k];
            if here.costs_m2[i] >= best {
                break;
            }
            let value = here.leaf_value(scenario, i);
            if value < best {
                best = value;
                here.pv[0] = i;
            }
        }
        return best;
    }
    here.order_and_bound(scenario, remaining, pv.first().copied());
    let mut best = f64::INFINITY;
    for k in 0..here.order.len() {
        let i = here.order[k];
        let cost = here.costs_m2[i];
        let reached_child = reached + cost;
        let limit = limit.min(reached + best);
        if here.prunes(i, reached_child, limit) {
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
                here.child(i),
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

/// The value of one path of `remaining` steps below `node`: the principal variation `pv` where it is
/// allowed, the cheapest child where it is not or has run out. Summed bottom-up, like a node's value.
/// Where the principal variation's turn satisfies the constraint only that child is computed, not
/// its siblings. The rollout runs before the threads share the tree, so its time is not divided
/// (LA-5 A=5 two AUVs: 2.5 % of a whole mission's instructions saved, about 3.5 % of its time on two
/// threads).
fn rollout(
    scenario: &Scenario,
    worker: &mut Worker,
    node: Node<'_>,
    remaining: usize,
    pv: &[usize],
) -> f64 {
    fn go(
        scenario: &Scenario,
        levels: &mut [Children],
        node: Node<'_>,
        remaining: usize,
        pv: &[usize],
        nodes: &mut u64,
    ) -> f64 {
        if remaining == 0 {
            return scenario.cost_to_go(node.t, node.beacon, node.ellipses);
        }
        let (here, below) = levels
            .split_first_mut()
            .expect("one level per remaining step");
        // Along the principal variation only its turn need be computed, while it satisfies the
        // constraint; where it does not, whether it is the fallback depends on its siblings.
        if let Some(&i) = pv.first() {
            if here.expand_one(scenario, node.t, node.beacon, node.ellipses, i) {
                return here.costs_m2[i]
                    + go(
                        scenario,
                        below,
                        here.child(i),
                        remaining - 1,
                        &pv[1..],
                        nodes,
                    );
            }
        } else if remaining == 1 && scenario.is_plain_paper() {
            *nodes += 1;
            let (_, cost) = scenario.least_transition_cost(
                node.t,
                node.beacon,
                node.ellipses,
                &mut here.violations_m,
            );
            return cost;
        }
        here.expand(scenario, node.t, node.beacon, node.ellipses);
        *nodes += 1;
        let i = pv
            .first()
            .copied()
            .filter(|i| here.allowed.contains(i))
            .unwrap_or_else(|| here.cheapest().0);
        here.costs_m2[i]
            + go(
                scenario,
                below,
                here.child(i),
                remaining - 1,
                pv.get(1..).unwrap_or(&[]),
                nodes,
            )
    }
    go(
        scenario,
        &mut worker.levels,
        node,
        remaining,
        pv,
        &mut worker.nodes_expanded,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::Mission;
    use crate::plan::{plan_mission, SearchMethod};

    /// The bounds the search prunes with (and the bounds of a node's children at once, the same bit
    /// for bit) never exceed the exact cost of the rest,
    /// on states of both paper missions (and the same states with their ellipses stretched), 1–4
    /// steps on, A = 5.
    #[test]
    fn the_lower_bound_is_admissible_on_the_paper_missions() {
        let missions = [
            include_str!("../../../config/paper-1auv.toml"),
            include_str!("../../../config/paper-2auv.toml"),
        ];
        let mut checked = 0;
        for text in missions {
            let mut m = Mission::parse(text, "bound").expect("a valid mission");
            m.planner.actions = 5;
            let scenario = m.scenario();
            let plan = plan_mission(
                &scenario,
                Strategy::LookAhead(2),
                m.beacon_start(),
                &m.initial_ellipses(),
                SearchMethod::BranchAndBound,
            );
            for t in (0..scenario.steps() - 5).step_by(23) {
                for stretch in [1.0, 0.3, 4.0] {
                    let ellipses: Vec<ErrorEllipse> = plan
                        .ellipses_at(t)
                        .iter()
                        .map(|e| ErrorEllipse {
                            epsbar_sq_m2: e.epsbar_sq_m2 * stretch,
                            ..*e
                        })
                        .collect();
                    let mut root = Children::new(&scenario, 0);
                    root.expand(&scenario, t, &plan.beacon[t], &ellipses);
                    // The children's bounds at once, for one to four steps.
                    let batched: Vec<Vec<f64>> = (1..=4)
                        .map(|remaining| {
                            let mut out = vec![0.0; scenario.turns().len()];
                            scenario.children_lower_bounds(
                                t + 1,
                                remaining,
                                &root.beacons,
                                &root.ellipses,
                                &root.range_sq_m2,
                                &mut out,
                            );
                            // This processor's version (AVX where it has it) and the portable
                            // one give the same bits.
                            let mut portable = vec![0.0; scenario.turns().len()];
                            scenario.children_lower_bounds_lanes(
                                t + 1,
                                remaining,
                                &root.beacons,
                                &root.ellipses,
                                &root.range_sq_m2,
                                &mut portable,
                            );
                            let bits =
                                |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            assert_eq!(bits(&out), bits(&portable), "t {t}, {remaining} steps");
                            out
                        })
                        .collect();
                    for &i in &root.allowed {
                        for remaining in 1..=4 {
                            let exact = exhaustive_value(
                                &scenario,
                                t + 1,
                                remaining,
                                &root.beacons[i],
                                root.ellipses_of(i),
                            );
                            let lower = scenario.future_cost_lower_bound(
                                t + 1,
                                remaining,
                                &root.beacons[i],
                                root.ellipses_of(i),
                                root.range_sq_of(i),
                            );
                            assert!(
                                lower <= exact * (1.0 + 1e-12),
                                "t {t}, child {i}, {remaining} steps: bound {lower} > exact {exact}"
                            );
                            // The batched bound is the same.
                            if let Some(batched) = batched.get(remaining - 1) {
                                assert_eq!(
                                    batched[i].to_bits(),
                                    lower.to_bits(),
                                    "t {t}, child {i}, {remaining} steps: batched bound {} vs {lower}",
                                    batched[i]
                                );
                            }
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert!(checked > 1000, "{checked} checks");
    }

    /// For each allowed child of `root`: the exact cost of the `remaining` steps below it, and its
    /// bound one at a time and batched.
    fn exact_and_bounds(
        scenario: &Scenario,
        root: &Children,
        remaining: usize,
    ) -> Vec<(usize, f64, f64, f64)> {
        let mut batched = vec![0.0; scenario.turns().len()];
        scenario.children_lower_bounds(
            root.t,
            remaining,
            &root.beacons,
            &root.ellipses,
            &root.range_sq_m2,
            &mut batched,
        );
        root.allowed
            .iter()
            .map(|&i| {
                let exact = exhaustive_value(
                    scenario,
                    root.t,
                    remaining,
                    &root.beacons[i],
                    root.ellipses_of(i),
                );
                let lower = scenario.future_cost_lower_bound(
                    root.t,
                    remaining,
                    &root.beacons[i],
                    root.ellipses_of(i),
                    root.range_sq_of(i),
                );
                (i, exact, lower, batched[i])
            })
            .collect()
    }

    proptest::proptest! {
        #![proptest_config(test_support::proptest_config(256))]

        /// On random problems (one to three AUVs anywhere within 800 m, each step's move up to
        /// 25 m in any direction; any beacon state, speed and turn limit up to 1.6 rad a step; any
        /// ellipses; A = 3, 5 or 7), the bounds the search prunes with, one at a time and batched,
        /// never exceed the exact cost of the rest, one to four steps on.
        #[test]
        fn the_lower_bound_is_admissible_on_random_problems(
            n in 1usize..=3,
            actions in proptest::sample::select(vec![3usize, 5, 7]),
            turn_rate in 0.01f64..0.16,
            speed in 0.3f64..3.0,
            starts in proptest::collection::vec((-800.0f64..800.0, -800.0f64..800.0), 3),
            moves in proptest::collection::vec((0.0f64..25.0, -std::f64::consts::PI..std::f64::consts::PI), 18),
            beacon in (-300.0f64..300.0, -300.0f64..300.0, -std::f64::consts::PI..std::f64::consts::PI),
            ellipses in proptest::collection::vec((0.2f64..5.0, 0.2f64..30.0, -std::f64::consts::PI..std::f64::consts::PI), 3),
            min_range in proptest::sample::select(vec![0.0f64, 50.0]),
        ) {
            use crate::geometry::{unit, Vec2};
            use crate::scenario::{test_params, ScenarioParams};
            let steps = 5;
            let params = ScenarioParams {
                steps,
                beacon_speed_mps: speed,
                max_turn_rate_rad_per_s: turn_rate,
                actions,
                min_range_m: min_range,
                max_range_m: 10_000.0,
                ..test_params()
            };
            let mut at: Vec<Vec2> = starts[..n].iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            let mut positions = at.clone();
            for t in 0..steps {
                for (j, p) in at.iter_mut().enumerate() {
                    let (len, angle) = moves[t * 3 + j];
                    *p += unit(angle) * len;
                }
                positions.extend_from_slice(&at);
            }
            let scenario = Scenario::from_positions(params, n, positions);
            let beacon = BeaconState::new(Vec2::new(beacon.0, beacon.1), beacon.2);
            let ellipses: Vec<ErrorEllipse> = ellipses[..n]
                .iter()
                .map(|&(e, eb, theta)| ErrorEllipse::from_parts(e, eb, theta))
                .collect();
            let mut root = Children::new(&scenario, 0);
            root.expand(&scenario, 0, &beacon, &ellipses);
            for remaining in 1..=4 {
                for (i, exact, lower, batched) in exact_and_bounds(&scenario, &root, remaining) {
                    for bound in [lower, batched] {
                        proptest::prop_assert!(
                            bound <= exact * (1.0 + 1e-12),
                            "child {i}, {remaining} steps: bound {bound} > exact {exact}"
                        );
                    }
                }
            }
        }
    }

    /// A child right on top of an AUV keeps the AUV's old axis at a zero range, so its axis is not
    /// its bearing: the bounds must take the bearing as unknown and stay admissible.
    #[test]
    fn a_beacon_on_an_auv_is_bounded_admissibly() {
        use crate::geometry::Vec2;
        // One AUV holding still at the origin; the beacon runs straight onto it.
        let scenario =
            Scenario::from_positions(crate::scenario::test_params(), 1, vec![Vec2::zeros(); 7]);
        let beacon = BeaconState::new(Vec2::new(-20.0, 0.0), 0.0);
        let ellipses = [ErrorEllipse {
            eps_sq_m2: 1.0,
            epsbar_sq_m2: 50.0,
            axis: Vec2::new(0.0, 500.0),
        }];
        let mut root = Children::new(&scenario, 0);
        root.expand(&scenario, 0, &beacon, &ellipses);
        let straight = 1;
        assert_eq!(root.range_sq_m2[straight], 0.0);
        for remaining in 1..=4 {
            let (_, exact, lower, batched) = exact_and_bounds(&scenario, &root, remaining)
                .into_iter()
                .find(|b| b.0 == straight)
                .expect("the straight child is allowed");
            for bound in [lower, batched] {
                assert!(
                    bound <= exact * (1.0 + 1e-12),
                    "{remaining} steps: bound {bound} > exact {exact}"
                );
            }
        }
    }
}
