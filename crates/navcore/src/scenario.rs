//! The planning problem: the survey AUVs' positions at every step, the model's parameters and the range
//! constraint (paper, eq. 8), and the one state transition that every planner uses.

use crate::beacon::{BeaconState, Turn, TurnSet};
use crate::ellipse::ErrorEllipse;
use crate::geometry::Vec2;
use crate::lanes::{Lanes, Real, V2, WIDTH};
use crate::options::{
    ErrorModel, Objective, PlanningOptions, RolloutPolicy, CONSTRAINT_COST_M2_PER_M,
    GREEDY_TIE_RELATIVE,
};
use crate::survey::SurveyPath;

/// The numbers that define a planning problem (the paper's Table I, plus the beacon's speed and A).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScenarioParams {
    /// τ, the ping and decision period (s).
    pub tau_s: f64,
    /// T, the mission length in steps.
    pub steps: usize,
    /// σ, the standard deviation of a range (m).
    pub range_sigma_m: f64,
    /// α, the growth of dead-reckoning variance (m²/s).
    pub alpha_m2_per_s: f64,
    /// s_B, the beacon's speed (m/s).
    pub beacon_speed_mps: f64,
    /// φ̇max, the beacon's largest turn rate (rad/s).
    pub max_turn_rate_rad_per_s: f64,
    /// A, the number of turn angles in the decision set.
    pub actions: usize,
    /// Dmin (m).
    pub min_range_m: f64,
    /// Dmax (m).
    pub max_range_m: f64,
}

/// A planning problem, with everything the search needs precomputed: the AUVs' planned positions at each
/// step t = 0..=T, the beacon's turns, and per-step bounds on how far the AUVs can move relative to it.
#[derive(Clone, Debug)]
pub struct Scenario {
    params: ScenarioParams,
    turns: TurnSet,
    n_auvs: usize,
    /// σ² (m²).
    sigma_sq_m2: f64,
    /// ατ (m²).
    alpha_tau_m2: f64,
    /// τ s_B, the beacon's run per step (m).
    beacon_step_m: f64,
    /// AUV j at step t is `auv_positions_m[t * n_auvs + j]`, for t in 0..=T.
    auv_positions_m: Vec<Vec2>,
    /// An upper bound on how far AUV j moves relative to the beacon from step t to t + 1:
    /// τ s_B + |x_j(t+1) − x_j(t)|, at `relative_step_m[t * n_auvs + j]`, for t in 0..T.
    relative_step_m: Vec<f64>,
    /// AUV j's move from step t to t + 1, at `[t * n_auvs + j]`, for the bound.
    auv_step_m: Vec<AuvStep>,
    /// cos δ for δ the largest turn, and whether δ ≥ π (any heading can be reached), for the bound.
    max_turn_cos: f64,
    turns_all_round: bool,
    /// A disc holding every place the beacon's turns take it to over one step, as (how far ahead
    /// of the node along its heading its centre lies, its radius): (s cos δ, s sin δ) for δ the
    /// largest turn, when δ ≤ π/2 (the places lie on an arc of half-angle δ, whose chord's
    /// middle is nearer to every one of them than s sin δ); (0, s) otherwise.
    first_places_disc: (f64, f64),
    /// AUV j receives the range of step t only when t ≡ j (mod this): 1 is every AUV at every step.
    range_turns: usize,
    /// The options beyond the paper (its defaults are the paper).
    options: PlanningOptions,
    /// Whether the options are the paper's model and objective with unit weights (the fast path).
    paper_objective: bool,
    /// The cost per metre of violation inside the tree: [`CONSTRAINT_COST_M2_PER_M`] with a cost-to-go,
    /// 0 without.
    tree_constraint_cost_m2_per_m: f64,
}

impl Scenario {
    /// The problem of supporting AUVs that follow `paths` (one per AUV, at least one).
    pub fn new(params: ScenarioParams, paths: &[SurveyPath]) -> Self {
        assert!(
            !paths.is_empty(),
            "a scenario needs at least one survey AUV"
        );
        let n_auvs = paths.len();
        let mut auv_positions_m = Vec::with_capacity((params.steps + 1) * n_auvs);
        for t in 0..=params.steps {
            let t_s = t as f64 * params.tau_s;
            auv_positions_m.extend(paths.iter().map(|p| p.position_at(t_s)));
        }
        Self::from_positions(params, n_auvs, auv_positions_m)
    }

    /// The problem for AUVs at the given positions: `positions_m[t * n_auvs + j]` for t in 0..=T.
    pub fn from_positions(params: ScenarioParams, n_auvs: usize, positions_m: Vec<Vec2>) -> Self {
        assert_eq!(
            positions_m.len(),
            (params.steps + 1) * n_auvs,
            "one position per AUV and step"
        );
        let beacon_step_m = params.tau_s * params.beacon_speed_mps;
        let relative_step_m = (0..params.steps * n_auvs)
            .map(|k| beacon_step_m + (positions_m[k + n_auvs] - positions_m[k]).norm())
            .collect();
        let auv_step_m = (0..params.steps * n_auvs)
            .map(|k| {
                let m = positions_m[k + n_auvs] - positions_m[k];
                let norm = m.norm();
                AuvStep {
                    m,
                    norm_m: norm,
                    delta_m: beacon_step_m + norm,
                }
            })
            .collect();
        let turns = TurnSet::new(
            params.actions,
            params.max_turn_rate_rad_per_s * params.tau_s,
        );
        let largest_turn = turns.turns()[turns.len() - 1];
        Self {
            params,
            max_turn_cos: largest_turn.rotation.x,
            first_places_disc: if largest_turn.angle_rad <= std::f64::consts::FRAC_PI_2 {
                (
                    beacon_step_m * largest_turn.rotation.x,
                    beacon_step_m * largest_turn.rotation.y,
                )
            } else {
                (0.0, beacon_step_m)
            },
            turns_all_round: largest_turn.angle_rad >= std::f64::consts::PI,
            turns,
            n_auvs,
            sigma_sq_m2: params.range_sigma_m * params.range_sigma_m,
            alpha_tau_m2: params.alpha_m2_per_s * params.tau_s,
            beacon_step_m,
            auv_positions_m: positions_m,
            relative_step_m,
            auv_step_m,
            range_turns: 1,
            options: PlanningOptions::default(),
            paper_objective: true,
            tree_constraint_cost_m2_per_m: 0.0,
        }
    }

    /// The same problem with the planning options beyond the paper (model, objective, weights,
    /// cost-to-go, geofences). `options.weights` must be empty or hold one weight per AUV.
    pub fn with_options(mut self, options: PlanningOptions) -> Self {
        assert!(
            options.weights.is_empty() || options.weights.len() == self.n_auvs,
            "one weight per AUV"
        );
        self.paper_objective = options.model == ErrorModel::Ellipse
            && options.objective == Objective::Sum
            && options.weights.iter().all(|&w| w == 1.0);
        self.tree_constraint_cost_m2_per_m = if options.cost_to_go_steps > 0 {
            CONSTRAINT_COST_M2_PER_M
        } else {
            0.0
        };
        self.options = options;
        self
    }

    /// The planning options ([`Self::with_options`]).
    pub fn options(&self) -> &PlanningOptions {
        &self.options
    }

    /// Whether leaves have a cost-to-go (K > 0).
    #[inline]
    pub fn has_cost_to_go(&self) -> bool {
        self.options.cost_to_go_steps > 0
    }

    /// AUV `j`'s weight in the objective (1 unless set).
    #[inline]
    pub fn weight(&self, j: usize) -> f64 {
        self.options.weights.get(j).copied().unwrap_or(1.0)
    }

    /// AUV `j`'s model after the ping of step `t` received along `beacon_to_auv` (or not received,
    /// when the AUVs take turns and it is not `j`'s): the scenario's error model.
    #[inline]
    pub fn after_ping(
        &self,
        t: usize,
        j: usize,
        old: &ErrorEllipse,
        beacon_to_auv: Vec2,
    ) -> ErrorEllipse {
        if !self.ranges_at(t, j) {
            return old.after_no_range(self.alpha_tau_m2);
        }
        match self.options.model {
            ErrorModel::Ellipse => {
                old.after_range(beacon_to_auv, self.sigma_sq_m2, self.alpha_tau_m2)
            }
            ErrorModel::Covariance => {
                old.after_range_covariance(beacon_to_auv, self.sigma_sq_m2, self.alpha_tau_m2)
            }
        }
    }

    /// How far the beacon at `position_m` is on the wrong side of the geofences (0: none).
    #[inline]
    pub fn geofence_violation_m(&self, position_m: Vec2) -> f64 {
        self.options
            .geofences
            .iter()
            .map(|g| g.violation_m(position_m))
            .sum()
    }

    /// The cost-to-go of a leaf at step `t` (the beacon in `beacon`, the AUVs' models `ellipses`):
    /// the beacon runs on for K = `cost_to_go_steps` steps (cut off at the end of the mission), straight
    /// or greedily (`cost_to_go_policy`), and this sums each step's objective plus [`CONSTRAINT_COST_M2_PER_M`] per metre of
    /// violation. 0 without a cost-to-go. Never negative.
    pub fn cost_to_go(&self, t: usize, beacon: &BeaconState, ellipses: &[ErrorEllipse]) -> f64 {
        let steps = self.options.cost_to_go_steps.min(self.steps() - t);
        if steps == 0 {
            return 0.0;
        }
        match self.options.model {
            ErrorModel::Ellipse => self.rollout(t, steps, beacon, ellipses, |e| *e),
            // The covariance is kept as (P_xx, P_xy, P_yy) throughout (only its trace is needed),
            // so that no step decomposes it.
            ErrorModel::Covariance => {
                self.rollout(t, steps, beacon, ellipses, |e| Covariance(e.covariance()))
            }
        }
    }

    /// [`Self::cost_to_go`]'s rollout of `steps` ≥ 1 steps from `beacon` at step `t`, each AUV's
    /// model `M` made from its ellipse by `model`.
    fn rollout<M: RolloutModel>(
        &self,
        t: usize,
        steps: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
        model: impl Fn(&ErrorEllipse) -> M,
    ) -> f64 {
        // Three rows of one model per AUV: the rollout's, and the greedy policy's trial and best.
        let n = self.n_auvs;
        let first = model(&ellipses[0]);
        let mut stack = [first; 3 * 8];
        let mut heap = Vec::new();
        let rows: &mut [M] = if n <= 8 {
            &mut stack[..3 * n]
        } else {
            heap.resize(3 * n, first);
            &mut heap
        };
        let (models, rest) = rows.split_at_mut(n);
        for (m, e) in models.iter_mut().zip(ellipses) {
            *m = model(e);
        }
        let mut total = 0.0;
        match self.options.cost_to_go_policy {
            RolloutPolicy::Straight => {
                let run = beacon.heading * self.beacon_step_m;
                for k in 1..=steps {
                    total += self.rollout_step(t + k, beacon.position_m + run * k as f64, models);
                }
            }
            RolloutPolicy::Greedy => {
                let (trial, best) = rest.split_at_mut(n);
                let mut state = *beacon;
                for k in 1..=steps {
                    let mut least = (f64::INFINITY, state);
                    for turn in self.turns.turns() {
                        let next = state.after(turn, self.beacon_step_m);
                        trial.copy_from_slice(models);
                        let cost = self.rollout_step(t + k, next.position_m, trial);
                        // The first turn is taken; a later one if it is cheaper beyond a tie.
                        if least.0.is_infinite()
                            || cost < least.0 - GREEDY_TIE_RELATIVE * least.0.abs()
                        {
                            least = (cost, next);
                            best.copy_from_slice(trial);
                        }
                    }
                    total += least.0;
                    state = least.1;
                    models.copy_from_slice(best);
                }
            }
        }
        total
    }

    /// One step of a rollout: the beacon pings from `position` at step `t`; updates `models` and
    /// returns the step's objective plus its constraint cost.
    #[inline]
    fn rollout_step<M: RolloutModel>(&self, t: usize, position: Vec2, models: &mut [M]) -> f64 {
        let (min_sq, max_sq) = (
            self.params.min_range_m.powi(2),
            self.params.max_range_m.powi(2),
        );
        let mut cost = 0.0;
        let mut violation = self.geofence_violation_m(position);
        for (j, (auv, model)) in self
            .auv_positions_at(t)
            .iter()
            .zip(models.iter_mut())
            .enumerate()
        {
            let beacon_to_auv = auv - position;
            let r_sq = beacon_to_auv.norm_squared();
            if r_sq < min_sq || r_sq > max_sq {
                violation += self.violation_m(r_sq.sqrt());
            }
            *model = model.after_ping(self, t, j, beacon_to_auv, r_sq);
            cost = self.aggregate(cost, j, model.cost_m2());
        }
        cost + CONSTRAINT_COST_M2_PER_M * violation
    }

    /// Adds AUV `j`'s `cost` to the step's objective so far, `acc`.
    #[inline]
    fn aggregate(&self, acc: f64, j: usize, cost: f64) -> f64 {
        if self.paper_objective {
            return acc + cost;
        }
        let weighted = self.weight(j) * cost;
        match self.options.objective {
            Objective::Sum => acc + weighted,
            Objective::Max => acc.max(weighted),
        }
    }

    /// The same problem where the AUVs take turns to range: at step t only AUV j with t ≡ j (mod
    /// `turns`) receives a range, the others dead-reckon through it (two-way travel time: one AUV
    /// interrogates the beacon per ping, or the replies would collide). `turns` = 1 (the default, the
    /// paper's model) is every AUV at every step; 0 is taken as 1.
    pub fn with_range_turns(mut self, turns: usize) -> Self {
        self.range_turns = turns.max(1);
        self
    }

    /// How many turns the AUVs take to range ([`Self::with_range_turns`]).
    pub fn range_turns(&self) -> usize {
        self.range_turns
    }

    /// Whether AUV `j` receives the range of step `t`.
    #[inline]
    pub fn ranges_at(&self, t: usize, j: usize) -> bool {
        self.range_turns == 1 || t % self.range_turns == j % self.range_turns
    }

    /// The parameters this problem was built from.
    pub fn params(&self) -> &ScenarioParams {
        &self.params
    }

    /// T, the number of steps.
    pub fn steps(&self) -> usize {
        self.params.steps
    }

    /// N, the number of survey AUVs.
    pub fn n_auvs(&self) -> usize {
        self.n_auvs
    }

    /// The decision set.
    pub fn turns(&self) -> &TurnSet {
        &self.turns
    }

    /// σ² (m²).
    pub fn sigma_sq_m2(&self) -> f64 {
        self.sigma_sq_m2
    }

    /// ατ (m²).
    pub fn alpha_tau_m2(&self) -> f64 {
        self.alpha_tau_m2
    }

    /// The AUVs' planned positions at step `t` (0..=T).
    #[inline]
    pub fn auv_positions_at(&self, t: usize) -> &[Vec2] {
        &self.auv_positions_m[t * self.n_auvs..(t + 1) * self.n_auvs]
    }

    /// How far a range `range_m` lies outside [Dmin, Dmax] (0 inside).
    #[inline]
    pub fn violation_m(&self, range_m: f64) -> f64 {
        (self.params.min_range_m - range_m).max(0.0) + (range_m - self.params.max_range_m).max(0.0)
    }

    /// The transition T(S_t, a) of the paper's dynamic program: the beacon at step `t` in `beacon` turns by
    /// `turn` and runs one period; every AUV receives a range at t + 1 (or, taking turns, those whose
    /// turn it is: [`Self::ranges_at`]; the others grow by ατ), and its ellipse in `from` is updated
    /// (eqs. 2–4) into `to`, and the squared range to it written to `range_sq_m2`. Returns the
    /// beacon's new state, the cost Σ_j (ε² + ε̄²) at t + 1 (eq. 13) and the constraint violation Σ_j of
    /// [`Self::violation_m`] (0 when eq. 8 holds), plus the geofences' ([`Self::geofence_violation_m`]).
    /// With options ([`Self::with_options`]) the model is the scenario's, the cost is the objective's
    /// (weighted sum or maximum over the AUVs), and with a cost-to-go it adds
    /// [`CONSTRAINT_COST_M2_PER_M`] per metre of violation.
    #[inline]
    pub fn transition(
        &self,
        t: usize,
        beacon: &BeaconState,
        turn: &Turn,
        from: &[ErrorEllipse],
        to: &mut [ErrorEllipse],
        range_sq_m2: &mut [f64],
    ) -> (BeaconState, f64, f64) {
        let next = beacon.after(turn, self.beacon_step_m);
        let (min_sq, max_sq) = (
            self.params.min_range_m.powi(2),
            self.params.max_range_m.powi(2),
        );
        let mut cost = 0.0;
        let mut violation = 0.0;
        let auvs = self.auv_positions_at(t + 1);
        if self.paper_objective {
            for (j, (((auv, old), new), range_sq)) in
                auvs.iter().zip(from).zip(to).zip(range_sq_m2).enumerate()
            {
                let beacon_to_auv = auv - next.position_m;
                let r_sq = beacon_to_auv.norm_squared();
                if r_sq < min_sq || r_sq > max_sq {
                    violation += self.violation_m(r_sq.sqrt());
                }
                *new = if self.ranges_at(t + 1, j) {
                    old.after_range(beacon_to_auv, self.sigma_sq_m2, self.alpha_tau_m2)
                } else {
                    old.after_no_range(self.alpha_tau_m2)
                };
                *range_sq = r_sq;
                cost += new.cost_m2();
            }
        } else {
            for (j, (((auv, old), new), range_sq)) in
                auvs.iter().zip(from).zip(to).zip(range_sq_m2).enumerate()
            {
                let beacon_to_auv = auv - next.position_m;
                let r_sq = beacon_to_auv.norm_squared();
                if r_sq < min_sq || r_sq > max_sq {
                    violation += self.violation_m(r_sq.sqrt());
                }
                *new = self.after_ping(t + 1, j, old, beacon_to_auv);
                *range_sq = r_sq;
                cost = self.aggregate(cost, j, new.cost_m2());
            }
        }
        if !self.options.geofences.is_empty() {
            violation += self.geofence_violation_m(next.position_m);
        }
        if self.tree_constraint_cost_m2_per_m > 0.0 && violation > 0.0 {
            cost += self.tree_constraint_cost_m2_per_m * violation;
        }
        (next, cost, violation)
    }

    /// Whether [`Self::transition`] is the paper's alone: ellipse model, unit-weight sum, every AUV
    /// ranged at every step, no geofence and no cost of violation (no cost-to-go). The planner's
    /// fast paths ([`Self::least_transition_cost`]) hold only then.
    #[inline]
    pub(crate) fn is_plain_paper(&self) -> bool {
        self.paper_objective
            && self.range_turns == 1
            && self.options.geofences.is_empty()
            && self.tree_constraint_cost_m2_per_m == 0.0
    }

    /// [`Self::transition`] when [`Self::is_plain_paper`]: the same operations in the same order
    /// (so the same bits), without the branches for the options.
    #[inline(always)]
    pub(crate) fn transition_plain(
        &self,
        t: usize,
        beacon: &BeaconState,
        turn: &Turn,
        from: &[ErrorEllipse],
        to: &mut [ErrorEllipse],
        range_sq_m2: &mut [f64],
    ) -> (BeaconState, f64, f64) {
        let next = beacon.after(turn, self.beacon_step_m);
        let (min_sq, max_sq) = (
            self.params.min_range_m.powi(2),
            self.params.max_range_m.powi(2),
        );
        let mut cost = 0.0;
        let mut violation = 0.0;
        let auvs = self.auv_positions_at(t + 1);
        for (((auv, old), new), range_sq) in auvs.iter().zip(from).zip(to).zip(range_sq_m2) {
            let beacon_to_auv = auv - next.position_m;
            let r_sq = beacon_to_auv.norm_squared();
            if r_sq < min_sq || r_sq > max_sq {
                violation += self.violation_m(r_sq.sqrt());
            }
            // Summed from the register, not read back from `new`.
            let after = old.after_range(beacon_to_auv, self.sigma_sq_m2, self.alpha_tau_m2);
            cost += after.cost_m2();
            *new = after;
            *range_sq = r_sq;
        }
        (next, cost, violation)
    }

    /// What the planner needs of a node whose children are leaves, without the children: the turn
    /// of least cost among those that satisfy the range constraint (the lowest turn among equals), or
    /// when none does the one that violates it least (the same tie rule as values), and that turn's
    /// cost. Only when [`Self::is_plain_paper`]; each cost and violation is computed with the same
    /// operations in the same order as [`Self::transition`]'s, so both are bit for bit the same. A
    /// turn is left as soon as its partial cost (a sum of non-negative terms) reaches the best cost of
    /// an allowed turn before it, since it could then neither be less nor win a tie.
    pub(crate) fn least_transition_cost(
        &self,
        t: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
        violations_m: &mut [f64],
    ) -> (usize, f64) {
        debug_assert!(self.is_plain_paper());
        let (min_sq, max_sq) = (
            self.params.min_range_m.powi(2),
            self.params.max_range_m.powi(2),
        );
        let auvs = self.auv_positions_at(t + 1);
        let (sigma_sq, alpha_tau) = (self.sigma_sq_m2, self.alpha_tau_m2);
        let mut best: Option<(usize, f64)> = None;
        for (i, turn) in self.turns.turns().iter().enumerate() {
            let heading = crate::geometry::rotate(beacon.heading, turn.rotation);
            let position = beacon.position_m + heading * self.beacon_step_m;
            let mut violation = 0.0;
            for auv in auvs {
                let r_sq = (auv - position).norm_squared();
                if r_sq < min_sq || r_sq > max_sq {
                    violation += self.violation_m(r_sq.sqrt());
                }
            }
            violations_m[i] = violation;
            if violation != 0.0 {
                continue;
            }
            let bound = best.map_or(f64::INFINITY, |b| b.1);
            let mut cost = 0.0;
            for (auv, old) in auvs.iter().zip(ellipses) {
                cost += old
                    .after_range(auv - position, sigma_sq, alpha_tau)
                    .cost_m2();
                if cost >= bound {
                    break;
                }
            }
            if cost < bound {
                best = Some((i, cost));
            }
        }
        if let Some(best) = best {
            return best;
        }
        // No turn is allowed: the least violation, as `Children::expand` picks it, and its cost.
        let least = violations_m.iter().copied().fold(f64::INFINITY, f64::min);
        let limit = least + crate::planner::TIE_RELATIVE * least;
        let i = violations_m
            .iter()
            .position(|&v| v <= limit)
            .expect("A ≥ 1");
        let heading = crate::geometry::rotate(beacon.heading, self.turns.turns()[i].rotation);
        let position = beacon.position_m + heading * self.beacon_step_m;
        let mut cost = 0.0;
        for (auv, old) in auvs.iter().zip(ellipses) {
            cost += old
                .after_range(auv - position, sigma_sq, alpha_tau)
                .cost_m2();
        }
        (i, cost)
    }

    /// A lower bound on the cost of the `remaining` steps after step `t`, from a node where the AUVs are
    /// at squared ranges `range_sq_m2` from the beacon in `beacon` with `ellipses`, whatever turns the
    /// beacon takes.
    ///
    /// Over one step an AUV moves at most Δ = τ s_B + |x_j(t+1) − x_j(t)| relative to the beacon, so from a
    /// range r its bearing turns by at most asin(Δ / r): sin²γ ≤ S = (Δ / r)² (or 1 when Δ ≥ r). Eq. 4 is
    /// 1 / ((1 − sin²γ)/ε̄² + sin²γ/ε²), increasing in ε̄² and, when ε̄ > ε, decreasing in sin²γ, so
    /// ε̄'² ≥ ε²ε̄² / (ε² + (ε̄² − ε²) S) + ατ; the range after the step is at least r − Δ. Iterating gives
    /// a lower bound on every future ε̄², and ε² is σ² after every range.
    ///
    /// When the AUVs take turns ([`Self::with_range_turns`]) an ellipse keeps its axis through the
    /// steps it is not ranged, both axes growing by ατ, while the bearing goes on turning: its next
    /// range sees the bearing turned by at most asin(D / r), D the sum of the Δ since the axis was set
    /// and r the range then. An axis set before step `t` (the AUV not ranged at `t`) may be at any
    /// angle, so its next range takes sin²γ ≤ 1.
    #[inline]
    pub(crate) fn future_cost_lower_bound(
        &self,
        t: usize,
        remaining: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
    ) -> f64 {
        if !self.paper_objective {
            return self.future_cost_lower_bound_with_options(
                t,
                remaining,
                beacon,
                ellipses,
                range_sq_m2,
            );
        }
        if self.range_turns > 1 {
            return self.future_cost_lower_bound_taking_turns(t, remaining, ellipses, range_sq_m2);
        }
        let runs = self.next_runs(beacon.heading.into());
        let mut total = 0.0;
        for (j, (ellipse, &range_sq)) in ellipses.iter().zip(range_sq_m2).enumerate() {
            self.ellipse_lower_bound_into(t, remaining, j, &runs, ellipse, range_sq, &mut total);
        }
        total
    }

    /// What the first step of [`Self::ellipse_lower_bound_into`] needs of a beacon heading
    /// `heading`: its run s u over the next step for u at either end of its turns.
    #[inline(always)]
    fn next_runs<T: Real>(&self, heading: V2<T>) -> NextRuns<T> {
        let turns = self.turns.turns();
        let s = T::splat(self.beacon_step_m);
        NextRuns {
            heading,
            clockwise: run_after(heading, &turns[0], s),
            anticlockwise: run_after(heading, &turns[turns.len() - 1], s),
        }
    }

    /// Whether [`Self::children_lower_bounds`] applies: the paper's objective, every AUV ranged at
    /// every step.
    #[inline]
    pub(crate) fn has_children_lower_bounds(&self) -> bool {
        self.paper_objective && self.range_turns == 1
    }

    /// [`Self::future_cost_lower_bound`] for `remaining` ≥ 1 steps of each of the children of a
    /// node at once (child i's beacon `beacons[i]`, its ellipses `ellipses[i * N..(i + 1) * N]`,
    /// likewise its squared ranges, at step `t`), into `out[i]`: the same bound, bit for bit. Only
    /// when [`Self::has_children_lower_bounds`]. (For one step it used to take a looser and
    /// cheaper bound, the beacon's next heading free, which the search refined one child at a
    /// time where it did not prune: the exact one in lanes took 2.8 % fewer instructions for a
    /// whole LA-5 mission, and 1.045–1.06× less time.)
    ///
    /// The children's (child, AUV) pairs are taken [`WIDTH`] at a time in [`Lanes`], so that one
    /// vector division or square root serves several chains (they are most of the search's time),
    /// on AVX where the processor has it: measured 1.35× faster for a whole LA-5 mission than one
    /// pair at a time, 1.05× on SSE2 alone.
    pub(crate) fn children_lower_bounds(
        &self,
        t: usize,
        remaining: usize,
        beacons: &[BeaconState],
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
        out: &mut [f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the processor has AVX, checked just above.
            unsafe {
                return self.children_lower_bounds_avx(
                    t,
                    remaining,
                    beacons,
                    ellipses,
                    range_sq_m2,
                    out,
                );
            }
        }
        self.children_lower_bounds_lanes(t, remaining, beacons, ellipses, range_sq_m2, out)
    }

    /// [`Self::children_lower_bounds`] compiled for processors with AVX, where [`Lanes`] fill one
    /// register instead of two (the same arithmetic, so the same bits).
    ///
    /// # Safety
    /// The processor must have AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn children_lower_bounds_avx(
        &self,
        t: usize,
        remaining: usize,
        beacons: &[BeaconState],
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
        out: &mut [f64],
    ) {
        self.children_lower_bounds_lanes(t, remaining, beacons, ellipses, range_sq_m2, out)
    }

    /// The body of [`Self::children_lower_bounds`], inlined into each processor's version.
    #[inline(always)]
    pub(crate) fn children_lower_bounds_lanes(
        &self,
        t: usize,
        remaining: usize,
        beacons: &[BeaconState],
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
        out: &mut [f64],
    ) {
        let n = self.n_auvs;
        // Lane l of a pass takes entry `first + l` of the children's (child, AUV) pairs, child-major as
        // `ellipses`; lanes past the end repeat the last pair, and their results are dropped.
        let pairs = beacons.len() * n;
        let limits = self.turn_limits::<Lanes>();
        out[..beacons.len()].fill(0.0);
        for first in (0..pairs).step_by(WIDTH) {
            let mut child = [0; WIDTH];
            let mut auv = [0; WIDTH];
            let [mut eps_sq, mut epsbar_sq, mut ax, mut ay, mut range_sq, mut hx, mut hy] =
                [Lanes::splat(0.0); 7];
            for l in 0..WIDTH {
                let p = (first + l).min(pairs - 1);
                (child[l], auv[l]) = (p / n, p % n);
                let e = &ellipses[p];
                eps_sq.0[l] = e.eps_sq_m2;
                epsbar_sq.0[l] = e.epsbar_sq_m2;
                ax.0[l] = e.axis.x;
                ay.0[l] = e.axis.y;
                range_sq.0[l] = range_sq_m2[p];
                hx.0[l] = beacons[child[l]].heading.x;
                hy.0[l] = beacons[child[l]].heading.y;
            }
            let axis = V2::new(ax, ay);
            let step = |k: usize| {
                let row = &self.auv_step_m[(t + k) * n..(t + k + 1) * n];
                let [mut mx, mut my, mut norm_m, mut delta_m] = [Lanes::splat(0.0); 4];
                for l in 0..WIDTH {
                    let a = &row[auv[l]];
                    mx.0[l] = a.m.x;
                    my.0[l] = a.m.y;
                    norm_m.0[l] = a.norm_m;
                    delta_m.0[l] = a.delta_m;
                }
                StepOf {
                    m: V2::new(mx, my),
                    norm_m,
                    delta_m,
                }
            };
            let runs = self.next_runs(V2::new(hx, hy));
            let totals = self.ellipse_chain(
                remaining, &limits, &runs, eps_sq, epsbar_sq, axis, range_sq, step,
            );
            for (l, total) in totals.to_array().into_iter().enumerate() {
                if first + l < pairs {
                    out[child[l]] += total;
                }
            }
        }
    }

    /// [`Self::future_cost_lower_bound`] with options beyond the paper: a lower bound on each AUV's
    /// summed cost, then their weighted sum, or (objective max) their weighted maximum, which bounds
    /// the sum over steps of each step's maximum from below. The constraint cost and the cost-to-go
    /// are never negative, so a bound on the tree's model costs alone stays admissible.
    fn future_cost_lower_bound_with_options(
        &self,
        t: usize,
        remaining: usize,
        beacon: &BeaconState,
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
    ) -> f64 {
        let runs = self.next_runs(beacon.heading.into());
        let mut total = 0.0;
        for (j, (ellipse, &range_sq)) in ellipses.iter().zip(range_sq_m2).enumerate() {
            let one = match self.options.model {
                ErrorModel::Ellipse => {
                    let mut one = 0.0;
                    if self.range_turns > 1 {
                        self.taking_turns_lower_bound_into(
                            t, remaining, j, ellipse, range_sq, &mut one,
                        );
                    } else {
                        self.ellipse_lower_bound_into(
                            t, remaining, j, &runs, ellipse, range_sq, &mut one,
                        );
                    }
                    one
                }
                ErrorModel::Covariance => self.covariance_lower_bound_one(t, remaining, j, ellipse),
            };
            let weighted = self.weight(j) * one;
            total = match self.options.objective {
                Objective::Sum => total + weighted,
                Objective::Max => f64::max(total, weighted),
            };
        }
        total
    }

    /// Adds AUV `j`'s part of [`Self::future_cost_lower_bound`] for the ellipse model, every AUV
    /// ranged at every step, to `total`.
    ///
    /// The first step's turn of the bearing is bounded exactly for a beacon that may take any turn
    /// within its largest, ±δ. Every AUV was ranged at the node's step, so `ellipse.axis` is the
    /// beacon-to-AUV vector a there (range r = |a|; a zero a, where the old axis was kept, bounds
    /// nothing). Over one step the vector becomes b = c − s u: c = a + m with m = x_j(t+1) − x_j(t)
    /// the AUV's move (known), s = τ s_B and u the beacon's unit heading after its turn, within δ
    /// of its heading h (`beacon.heading`; every turn of the decision set is). b lies on the circle
    /// of radius s about c; when |c| > s its direction, seen from c's, rises monotonically from its
    /// least (−β, β = asin(s / |c|), at the tangent from the origin) to its largest (+β, the other
    /// tangent) and falls back around the circle, so over the arc of reachable u it spans an
    /// interval whose ends are the tangents' bearings where their u can be reached and otherwise
    /// the bearings at the ends of the arc. The interval is narrower than π, so sin² of its angle
    /// from a is largest at one of its ends unless a perpendicular to a lies inside it, where it is
    /// 1 ([`first_turn_sin_sq_ratio`]).
    ///
    /// At the second step (k = 1) the beacon is at one of the A places its turns take it to, and
    /// the turn of the bearing over the step is bounded from each for any heading
    /// ([`Self::second_turn_sin_sq_ratio`]). At a later step k the bearing is no longer known, but
    /// the AUV's positions are, and the beacon is within (k − 1) s of one of those places, so
    /// within (k − 1) s + s sin δ of the centre of the disc that holds them (`first_places_disc`):
    /// [`later_turn_sin_sq_ratio`] bounds the turn from them alone. No step's bound waits on the
    /// one before it.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn ellipse_lower_bound_into(
        &self,
        t: usize,
        remaining: usize,
        j: usize,
        runs: &NextRuns<f64>,
        ellipse: &ErrorEllipse,
        range_sq: f64,
        total: &mut f64,
    ) {
        if remaining == 0 {
            return;
        }
        let n = self.n_auvs;
        *total += self.ellipse_chain(
            remaining,
            &self.turn_limits(),
            runs,
            ellipse.eps_sq_m2,
            ellipse.epsbar_sq_m2,
            ellipse.axis.into(),
            range_sq,
            |k| StepOf::from(&self.auv_step_m[(t + k) * n + j]),
        );
    }

    /// [`Self::ellipse_lower_bound_into`]'s sum over `remaining` ≥ 1 steps, for one AUV's ε², ε̄²,
    /// axis and squared range at the node, `step(k)` its move over the node's step plus k; or for
    /// one per lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn ellipse_chain<T: Real>(
        &self,
        remaining: usize,
        limits: &TurnLimits<T>,
        runs: &NextRuns<T>,
        eps_sq: T,
        epsbar_sq: T,
        axis: V2<T>,
        range_sq: T,
        step: impl Fn(usize) -> StepOf<T>,
    ) -> T {
        let (sigma_sq, alpha_tau) = (T::splat(self.sigma_sq_m2), T::splat(self.alpha_tau_m2));
        let first = step(0);
        let (num, den) = first_turn_sin_sq_ratio(limits, runs, axis, range_sq, first.m);
        let mut epsbar_sq = epsbar_sq_lower_bound_ratio(eps_sq, epsbar_sq, num, den) + alpha_tau;
        let mut total = sigma_sq + epsbar_sq;
        // c_k = a + m_0 + … + m_(k−1): the AUV at step t + k less the beacon at the node.
        let mut c = node_to_auv(axis, range_sq) + first.m;
        for k in 1..remaining {
            let step = step(k);
            let (num, den) = if k == 1 {
                self.second_turn_sin_sq_ratio(runs.heading, c, &step, limits.s)
            } else {
                // The beacon is within (k − 1) s of one of those places, so within
                // (k − 1) s + s sin δ of their centre.
                let (ahead, radius) = self.first_places_disc;
                let reach = T::splat((k - 1) as f64 * self.beacon_step_m + radius);
                let from_centre = c - runs.heading.scale(T::splat(ahead));
                later_turn_sin_sq_ratio(from_centre, reach, &step, limits.s)
            };
            epsbar_sq = epsbar_sq_lower_bound_ratio(sigma_sq, epsbar_sq, num, den) + alpha_tau;
            total = total + (sigma_sq + epsbar_sq);
            c = c + step.m;
        }
        total
    }

    /// The bound on sin²γ at the second step (k = 1) of [`Self::ellipse_chain`], as a ratio num /
    /// den: the beacon is then at one of A known places, the node's position plus its run s u_i for
    /// each turn i from `heading`, so the bearing before the step is c − s u_i (`c` = c_1, the
    /// AUV at step t + 1 less the beacon at the node), and from each the turn of the bearing over
    /// the step is bounded for any heading ([`any_heading_turn_sin_sq_ratio`], with the AUV's
    /// move `step`); the largest of the A bounds holds whichever turn the beacon took.
    #[inline(always)]
    fn second_turn_sin_sq_ratio<T: Real>(
        &self,
        heading: V2<T>,
        c: V2<T>,
        step: &StepOf<T>,
        s: T,
    ) -> (T, T) {
        let (mut num, mut den) = (T::splat(0.0), T::splat(1.0));
        for turn in self.turns.turns() {
            let bearing = c - run_after(heading, turn, s);
            let (n, d) = any_heading_turn_sin_sq_ratio(bearing, bearing.norm_squared(), step.m, s);
            let larger = (n * den).gt(num * d);
            num = T::select(larger, n, num);
            den = T::select(larger, d, den);
        }
        (num, den)
    }

    /// The constants of [`first_turn_sin_sq_ratio`].
    #[inline(always)]
    fn turn_limits<T: Real>(&self) -> TurnLimits<T> {
        TurnLimits {
            s: T::splat(self.beacon_step_m),
            max_turn_cos: T::splat(self.max_turn_cos),
            all_round: T::mask(self.turns_all_round),
        }
    }

    /// AUV `j`'s part of [`Self::future_cost_lower_bound`] for the covariance model, whatever the
    /// bearings. With m a lower bound on the smallest eigenvalue of the predicted P + ατ I, P + ατ I
    /// ⪰ m I, so the information after a range along u is at most I/m + u uᵀ/σ² and the covariance at
    /// least its inverse, whose eigenvalues are m (across u) and mσ²/(m + σ²) (along u): trace P' ≥
    /// m + mσ²/(m + σ²) and λmin(P') ≥ mσ²/(m + σ²). Without a range P' = P + ατ I: trace ≥ 2m.
    fn covariance_lower_bound_one(
        &self,
        t: usize,
        remaining: usize,
        j: usize,
        ellipse: &ErrorEllipse,
    ) -> f64 {
        let sigma_sq = self.sigma_sq_m2;
        let mut lambda_min = ellipse.eps_sq_m2.min(ellipse.epsbar_sq_m2).max(0.0);
        let mut total = 0.0;
        for k in 0..remaining {
            let m = lambda_min + self.alpha_tau_m2;
            if self.ranges_at(t + k + 1, j) {
                let along = m * sigma_sq / (m + sigma_sq);
                total += m + along;
                lambda_min = along;
            } else {
                total += 2.0 * m;
                lambda_min = m;
            }
        }
        total
    }

    /// [`Self::future_cost_lower_bound`] when the AUVs take turns to range.
    fn future_cost_lower_bound_taking_turns(
        &self,
        t: usize,
        remaining: usize,
        ellipses: &[ErrorEllipse],
        range_sq_m2: &[f64],
    ) -> f64 {
        let mut total = 0.0;
        for (j, (ellipse, &range_sq)) in ellipses.iter().zip(range_sq_m2).enumerate() {
            self.taking_turns_lower_bound_into(t, remaining, j, ellipse, range_sq, &mut total);
        }
        total
    }

    /// Adds AUV `j`'s part of [`Self::future_cost_lower_bound_taking_turns`] to `total`.
    fn taking_turns_lower_bound_into(
        &self,
        t: usize,
        remaining: usize,
        j: usize,
        ellipse: &ErrorEllipse,
        range_sq: f64,
        total: &mut f64,
    ) {
        let mut eps_sq = ellipse.eps_sq_m2;
        let mut epsbar_sq = ellipse.epsbar_sq_m2;
        let mut range_m = range_sq.sqrt();
        // The range when the axis was set (a lower bound), and how far the AUV has moved
        // relative to the beacon since; None: the axis may be at any angle.
        let mut axis: Option<(f64, f64)> = self.ranges_at(t, j).then_some((range_m, 0.0));
        for k in 0..remaining {
            let delta_m = self.relative_step_m[(t + k) * self.n_auvs + j];
            if let Some((_, moved_m)) = axis.as_mut() {
                *moved_m += delta_m;
            }
            range_m = (range_m - delta_m).max(0.0);
            if !self.ranges_at(t + k + 1, j) {
                eps_sq += self.alpha_tau_m2;
                epsbar_sq += self.alpha_tau_m2;
                *total += eps_sq + epsbar_sq;
                continue;
            }
            let sin_sq_max = match axis {
                Some((r_m, moved_m)) if r_m > moved_m => (moved_m / r_m).powi(2),
                _ => 1.0,
            };
            epsbar_sq = epsbar_sq_lower_bound(eps_sq, epsbar_sq, sin_sq_max, self.alpha_tau_m2);
            eps_sq = self.sigma_sq_m2;
            *total += eps_sq + epsbar_sq;
            axis = Some((range_m, 0.0));
        }
    }
}

/// AUV j's move m = x_j(t+1) − x_j(t) over one step, and what the bound needs of it.
#[derive(Clone, Copy, Debug)]
struct AuvStep {
    m: Vec2,
    /// |m|.
    norm_m: f64,
    /// Δ = τ s_B + |m| (as `relative_step_m`).
    delta_m: f64,
}

/// [`AuvStep`] over [`Real`]: one AUV's, or one per lane.
#[derive(Clone, Copy)]
struct StepOf<T> {
    m: V2<T>,
    norm_m: T,
    delta_m: T,
}

impl From<&AuvStep> for StepOf<f64> {
    #[inline(always)]
    fn from(step: &AuvStep) -> Self {
        Self {
            m: step.m.into(),
            norm_m: step.norm_m,
            delta_m: step.delta_m,
        }
    }
}

/// The beacon's run s u over the next step for u at either end of its turns from `heading`.
#[derive(Clone, Copy)]
struct NextRuns<T> {
    heading: V2<T>,
    clockwise: V2<T>,
    anticlockwise: V2<T>,
}

/// The constants of [`first_turn_sin_sq_ratio`]: s = τ s_B, cos δ for the largest turn δ, and
/// whether δ ≥ π.
#[derive(Clone, Copy)]
struct TurnLimits<T: Real> {
    s: T,
    max_turn_cos: T,
    all_round: T::Mask,
}

/// The beacon's run over one step of length `s` from `heading` after `turn`: the heading rotated
/// by the turn (as `geometry::rotate`), times s.
#[inline(always)]
fn run_after<T: Real>(heading: V2<T>, turn: &Turn, s: T) -> V2<T> {
    let (x, y) = (T::splat(turn.rotation.x), T::splat(turn.rotation.y));
    V2::new(heading.x * x - heading.y * y, heading.x * y + heading.y * x).scale(s)
}

/// The first step's bound on sin²γ of [`Scenario::ellipse_lower_bound_into`] for a beacon that may
/// head anywhere (b anywhere on the circle of radius `s` about c = a + m), as a ratio num / den:
/// with α' = min(α, π − α) for α the angle between a and c, and β = asin(s / |c|),
/// sin²(α' + β) = (|a × c| √(|c|² − s²) + |a · c| s)² / (r² |c|⁴) while α' + β < π/2, else 1 / 1
/// (and when r = 0 or |c| ≤ s). Without branches.
#[inline(always)]
fn any_heading_turn_sin_sq_ratio<T: Real>(axis: V2<T>, range_sq: T, m: V2<T>, s: T) -> (T, T) {
    let c = axis + m;
    let c_sq = c.norm_squared();
    let cross = axis.perp(m).abs();
    let dot = axis.dot(c).abs();
    let s_sq = s * s;
    let q = (c_sq - s_sq).max(T::splat(0.0)).sqrt();
    let sin_scaled = cross * q + dot * s;
    let bounded = range_sq.gt(T::splat(0.0)) & c_sq.gt(s_sq) & (dot * q).gt(cross * s);
    (
        T::select(bounded, sin_scaled * sin_scaled, T::splat(1.0)),
        T::select(bounded, range_sq * c_sq * c_sq, T::splat(1.0)),
    )
}

/// [`epsbar_sq_lower_bound`] without ατ, for sin²γ ≤ num / den, multiplied through by den (no
/// division for the ratio).
#[inline(always)]
fn epsbar_sq_lower_bound_ratio<T: Real>(eps_sq: T, epsbar_sq: T, num: T, den: T) -> T {
    let d = T::select(
        epsbar_sq.gt(eps_sq),
        eps_sq * den + (epsbar_sq - eps_sq) * num,
        eps_sq * den,
    );
    eps_sq * epsbar_sq * den / d
}

/// The bound on sin²γ of [`Scenario::ellipse_lower_bound_into`] for a later step from a range (at
/// least) `range_m`, the relative move at most `delta_m` long and its part across the bearing at
/// most `perp_m` (≤ `delta_m`), as a ratio num / den (no division): (P², r² + Δ² − 2r√(Δ² − P²))
/// below the tangent, (Δ², r²) beyond it, (1, 1) when r ≤ Δ.
/// Without branches.
#[inline(always)]
fn turn_sin_sq_bound_ratio<T: Real>(range_m: T, delta_m: T, perp_m: T) -> (T, T) {
    let range_sq = range_m * range_m;
    let p_sq = perp_m * perp_m;
    let delta_sq = delta_m * delta_m;
    let below_tangent = perp_m.lt(delta_m) & (p_sq * range_sq).lt(delta_sq * (range_sq - delta_sq));
    let below_den =
        range_sq + delta_sq - T::splat(2.0) * range_m * (delta_sq - p_sq).max(T::splat(0.0)).sqrt();
    let near = range_m.le(delta_m);
    (
        T::select(
            near,
            T::splat(1.0),
            T::select(below_tangent, p_sq, delta_sq),
        ),
        T::select(
            near,
            T::splat(1.0),
            T::select(below_tangent, below_den, range_sq),
        ),
    )
}

/// The beacon-to-AUV vector a at a node from an AUV's `axis` and squared range: the axis, unless
/// the range is zero, where the axis is the AUV's old one and a is zero.
#[inline(always)]
fn node_to_auv<T: Real>(axis: V2<T>, range_sq: T) -> V2<T> {
    V2::select(range_sq.gt(T::splat(0.0)), axis, V2::zeros())
}

/// The bound on sin²γ at a later step k ≥ 1 of [`Scenario::ellipse_lower_bound_into`] as a ratio
/// num / den, from `c` = c_k = a + m_0 + … + m_(k−1), the AUV at step t + k less the beacon at
/// the node (known), `reach` = k s, how far the beacon may have run since, the step's AUV move
/// `step` and the beacon's run `s`. The bearing before the step is b = c − D with |D| ≤ k s, so
/// |b| ≥ |c| − k s and its direction e is within ω = asin(k s / |c|) of c's: with ψ ∈ [0, π/2]
/// the angle between c and the line of m, |e × m| ≤ |m| sin(ψ + ω) = (|c × m| cos ω + |c · m|
/// sin ω) / |c| while ψ + ω < π/2, else ≤ |m|. Over the step b becomes b + d, d = m − s u = ρ e +
/// p e⊥, |d| ≤ Δ = s + |m| and |p| ≤ P = |e × m| + s; from a range r > Δ, sin γ = |p| / √((r +
/// ρ)² + p²) ≤ |p| / √((r − √(Δ² − p²))² + p²) =: f(|p|). f rises on [0, p*] to its maximum Δ / r
/// at the tangent p* = Δ √(1 − Δ²/r²) and falls after it, so sin²γ ≤ f(P)² = P² / (r² + Δ² −
/// 2r√(Δ² − P²)) when P < p*, (Δ / r)² otherwise, and 1 when r ≤ Δ. Without branches.
#[inline(always)]
fn later_turn_sin_sq_ratio<T: Real>(c: V2<T>, reach: T, step: &StepOf<T>, s: T) -> (T, T) {
    let one = T::splat(1.0);
    let c_norm = c.norm();
    let inv_c = one / c_norm;
    let sin_w = (reach * inv_c).min(one);
    let cos_w = (one - sin_w * sin_w).sqrt();
    let (cross, dot) = (c.perp(step.m).abs(), c.dot(step.m).abs());
    let narrow = sin_w.lt(one) & (dot * cos_w - cross * sin_w).gt(T::splat(0.0));
    let auv_perp_m = T::select(
        narrow,
        ((cross * cos_w + dot * sin_w) * inv_c).min(step.norm_m),
        step.norm_m,
    );
    turn_sin_sq_bound_ratio(
        (c_norm - reach).max(T::splat(0.0)),
        step.delta_m,
        auv_perp_m + s,
    )
}

/// [`Scenario::ellipse_lower_bound_into`]'s first turn bound from the node's beacon-to-AUV vector
/// `axis` = a (squared length `range_sq`), the AUV's move `m` and the beacon's next runs, without
/// branches (so that the bounds of a node's children overlap). With c = a + m and q = √(|c|² −
/// s²), the bearing b = c − s u is at a tangent of the circle about c for u = (s c ± q c⊥) / |c|²,
/// along q c ∓ s c⊥; such a u is within the turns of the heading h when u · h ≥ cos δ. The
/// bearings at the ends of the interval are the tangents' where they can be reached, else the
/// bearing of the end of the turns that lies further that way (compared by tan, (c × b) / (c · b),
/// c · b > 0 as |c| > s). sin²γ is (a × b)² / (r² |b|²) at the end where it is larger, or 1 when
/// a · b changes sign between the ends (a perpendicular lies between them), or when r = 0 or
/// |c| ≤ s.
#[inline(always)]
fn first_turn_sin_sq_ratio<T: Real>(
    limits: &TurnLimits<T>,
    runs: &NextRuns<T>,
    axis: V2<T>,
    range_sq: T,
    m: V2<T>,
) -> (T, T) {
    let s = limits.s;
    let c = axis + m;
    let c_sq = c.norm_squared();
    let s_sq = s * s;
    let q = (c_sq - s_sq).max(T::splat(0.0)).sqrt();
    let c_perp = V2::new(-c.y, c.x);
    let (c_dot_h, c_cross_h) = (c.dot(runs.heading), c.perp(runs.heading));
    let reach = c_sq * limits.max_turn_cos;
    // The tangent turning the bearing clockwise (offset −β from c), and anticlockwise (+β).
    let clockwise_tangent = limits.all_round | (s * c_dot_h + q * c_cross_h).ge(reach);
    let anticlockwise_tangent = limits.all_round | (s * c_dot_h - q * c_cross_h).ge(reach);
    let (end_cw, end_acw) = (c - runs.clockwise, c - runs.anticlockwise);
    // Whether end_cw's offset from c is anticlockwise of end_acw's.
    let cw_further_anticlockwise =
        (c.perp(end_cw) * c.dot(end_acw)).gt(c.perp(end_acw) * c.dot(end_cw));
    let end_low = V2::select(cw_further_anticlockwise, end_acw, end_cw);
    let end_high = V2::select(cw_further_anticlockwise, end_cw, end_acw);
    let low = V2::select(clockwise_tangent, c.scale(q) - c_perp.scale(s), end_low);
    let high = V2::select(
        anticlockwise_tangent,
        c.scale(q) + c_perp.scale(s),
        end_high,
    );
    let (cross_low, dot_low) = (axis.perp(low), axis.dot(low));
    let (cross_high, dot_high) = (axis.perp(high), axis.dot(high));
    let (num_low, den_low) = (cross_low * cross_low, range_sq * low.norm_squared());
    let (num_high, den_high) = (cross_high * cross_high, range_sq * high.norm_squared());
    let low_larger = (num_low * den_high).ge(num_high * den_low);
    let bounded =
        range_sq.gt(T::splat(0.0)) & c_sq.gt(s_sq) & (dot_low * dot_high).gt(T::splat(0.0));
    let one = T::splat(1.0);
    (
        T::select(bounded, T::select(low_larger, num_low, num_high), one),
        T::select(bounded, T::select(low_larger, den_low, den_high), one),
    )
}

/// The least ε̄'² of eq. 4 over a bearing turned by γ with sin²γ ≤ `sin_sq_max`, from ε² and ε̄²: when
/// ε̄ > ε it decreases in sin²γ, so the largest turn gives it; otherwise it is at least ε².
#[inline]
fn epsbar_sq_lower_bound(eps_sq: f64, epsbar_sq: f64, sin_sq_max: f64, alpha_tau_m2: f64) -> f64 {
    let denom = if epsbar_sq > eps_sq {
        eps_sq + (epsbar_sq - eps_sq) * sin_sq_max
    } else {
        eps_sq
    };
    eps_sq * epsbar_sq / denom + alpha_tau_m2
}

/// One AUV's model in a cost-to-go rollout.
trait RolloutModel: Copy {
    /// The model after the ping of step `t` from `beacon_to_auv` away (`r_sq` its squared length).
    fn after_ping(
        &self,
        scenario: &Scenario,
        t: usize,
        j: usize,
        beacon_to_auv: Vec2,
        r_sq: f64,
    ) -> Self;
    /// Its cost, ε² + ε̄² or trace P (m²).
    fn cost_m2(&self) -> f64;
}

impl RolloutModel for ErrorEllipse {
    #[inline]
    fn after_ping(
        &self,
        scenario: &Scenario,
        t: usize,
        j: usize,
        beacon_to_auv: Vec2,
        _: f64,
    ) -> Self {
        scenario.after_ping(t, j, self, beacon_to_auv)
    }

    #[inline]
    fn cost_m2(&self) -> f64 {
        ErrorEllipse::cost_m2(self)
    }
}

/// A covariance as (P_xx, P_xy, P_yy), updated as the AUV's EKF does: P += ατ I, then the range
/// update along the bearing with R = σ².
#[derive(Clone, Copy)]
struct Covariance((f64, f64, f64));

impl RolloutModel for Covariance {
    #[inline]
    fn after_ping(&self, scenario: &Scenario, t: usize, j: usize, v: Vec2, r_sq: f64) -> Self {
        let q = scenario.alpha_tau_m2;
        let (p_xx, p_xy, p_yy) = self.0;
        let (mut xx, mut xy, mut yy) = (p_xx + q, p_xy, p_yy + q);
        if scenario.ranges_at(t, j) && r_sq > 0.0 {
            let (pvx, pvy) = (xx * v.x + xy * v.y, xy * v.x + yy * v.y);
            let s = v.x * pvx + v.y * pvy + scenario.sigma_sq_m2 * r_sq;
            xx -= pvx * pvx / s;
            xy -= pvx * pvy / s;
            yy -= pvy * pvy / s;
        }
        Covariance((xx, xy, yy))
    }

    #[inline]
    fn cost_m2(&self) -> f64 {
        self.0 .0 + self.0 .2
    }
}

/// The paper's Table I numbers with a 2 m/s beacon, A = 3, no minimum range and a 1 km maximum, over
/// 6 steps: a base for unit tests' problems, which change what they test.
#[cfg(test)]
pub(crate) fn test_params() -> ScenarioParams {
    ScenarioParams {
        tau_s: 10.0,
        steps: 6,
        range_sigma_m: 1.0,
        alpha_m2_per_s: 0.1,
        beacon_speed_mps: 2.0,
        max_turn_rate_rad_per_s: 0.07,
        actions: 3,
        min_range_m: 0.0,
        max_range_m: 1000.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every place the beacon's turns take it to over one step lies in `first_places_disc`, for
    /// decision sets of 1 to 9 turns up to ±π, whatever the heading; and for turns within ±π/2
    /// the disc is no larger than the arc needs (a place at each end lies on its edge).
    #[test]
    fn the_first_places_disc_holds_every_place_of_the_decision_set() {
        for actions in 1..=9 {
            for max_turn_rad in [0.0, 0.1, 0.7, 1.2, std::f64::consts::FRAC_PI_2, 2.0, 3.1] {
                let params = ScenarioParams {
                    steps: 1,
                    max_turn_rate_rad_per_s: max_turn_rad / 10.0,
                    actions,
                    ..test_params()
                };
                let scenario = Scenario::from_positions(params, 1, vec![Vec2::zeros(); 2]);
                let (ahead, radius) = scenario.first_places_disc;
                let mut farthest: f64 = 0.0;
                for heading_rad in [0.0, 0.4, -2.5, 3.0] {
                    let beacon = BeaconState::new(Vec2::new(30.0, -40.0), heading_rad);
                    let centre = beacon.position_m + beacon.heading * ahead;
                    for turn in scenario.turns().turns() {
                        let place = beacon.after(turn, scenario.beacon_step_m).position_m;
                        let distance = (place - centre).norm();
                        assert!(
                            distance <= radius * (1.0 + 1e-12) + 1e-12,
                            "A = {actions}, δ = {max_turn_rad}: a place {distance} m from the \
                             centre, radius {radius} m"
                        );
                        farthest = farthest.max(distance);
                    }
                }
                if actions >= 2 && max_turn_rad <= std::f64::consts::FRAC_PI_2 {
                    assert!(
                        farthest >= radius * (1.0 - 1e-9),
                        "A = {actions}, δ = {max_turn_rad}: radius {radius} m, farthest {farthest}"
                    );
                }
            }
        }
    }
}
