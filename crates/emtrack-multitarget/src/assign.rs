//! The minimum-cost partial assignment both the associator (candidates to tracks) and GOSPA
//! (tracks to the truth) need, over `pathfinding`'s Kuhn–Munkres.
//!
//! Every row may stay unassigned at a cost of its own; a pair may be forbidden (outside a gate).
//! That is the rectangular problem padded with one "unassigned" column per row, solved as a
//! maximum of savings `unassigned[i] − cost(i, j)`: only pairs cheaper than leaving their row
//! unassigned are ever worth taking, and the padding guarantees a complete assignment exists.
//! Kuhn–Munkres wants totally ordered weights, so the savings are fixed-point integers scaled
//! to the problem: the largest saving is `2^50 / rows`, so that a whole assignment's sum stays
//! below `2^50` and the resolution is `2^-50 × rows` of the largest saving (whatever the units:
//! a NIS, or GOSPA's `d^p` with any `c` and `p`).

use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;

/// The sum of a whole assignment's weights stays below this.
const TOTAL: f64 = (1u64 << 50) as f64;
/// The weight of a forbidden pair: more negative than any sum of allowed savings.
const FORBIDDEN: i64 = -(1 << 60);

/// The column of each row (`None`: unassigned) that minimizes the sum of the assigned pairs'
/// `cost(i, j)` plus `unassigned[i]` for the rows left out. `cost` returns `None` for a
/// forbidden pair and is called once per pair; a pair not cheaper than its row's unassigned
/// cost is never taken. Non-finite costs are forbidden pairs.
pub fn assign(
    columns: usize,
    unassigned: &[f64],
    mut cost: impl FnMut(usize, usize) -> Option<f64>,
) -> Vec<Option<usize>> {
    let rows = unassigned.len();
    if rows == 0 {
        return Vec::new();
    }
    // The savings of the pairs worth taking (`None`: forbidden), then their scale.
    let savings: Vec<Option<f64>> = (0..rows * columns)
        .map(|k| {
            let (i, j) = (k / columns.max(1), k % columns.max(1));
            cost(i, j)
                .filter(|c| c.is_finite() && unassigned[i].is_finite() && *c < unassigned[i])
                .map(|c| unassigned[i] - c)
                .filter(|s| s.is_finite())
        })
        .collect();
    let largest = savings.iter().flatten().fold(0.0f64, |a, s| a.max(*s));
    if largest <= 0.0 {
        return vec![None; rows];
    }
    let scale = TOTAL / rows as f64 / largest;
    let weights = Matrix::from_fn(rows, columns + rows, |(i, j)| {
        if j >= columns {
            return if j - columns == i { 0 } else { FORBIDDEN };
        }
        savings[i * columns + j].map_or(FORBIDDEN, |s| (s * scale).round() as i64)
    });
    let (_, chosen) = kuhn_munkres(&weights);
    chosen
        .into_iter()
        .enumerate()
        .map(|(i, j)| (j < columns && weights[(i, j)] > FORBIDDEN).then_some(j))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Every partial assignment, by brute force: the reference for small problems.
    fn brute_force(cost: &[Vec<Option<f64>>], unassigned: &[f64]) -> f64 {
        fn go(
            i: usize,
            used: &mut Vec<bool>,
            cost: &[Vec<Option<f64>>],
            unassigned: &[f64],
        ) -> f64 {
            if i == unassigned.len() {
                return 0.0;
            }
            let mut best = unassigned[i] + go(i + 1, used, cost, unassigned);
            for j in 0..used.len() {
                if let Some(c) = cost[i][j]
                    && !used[j]
                {
                    used[j] = true;
                    best = best.min(c + go(i + 1, used, cost, unassigned));
                    used[j] = false;
                }
            }
            best
        }
        let columns = cost.first().map_or(0, Vec::len);
        go(0, &mut vec![false; columns], cost, unassigned)
    }

    fn total(cost: &[Vec<Option<f64>>], unassigned: &[f64], chosen: &[Option<usize>]) -> f64 {
        chosen
            .iter()
            .enumerate()
            .map(|(i, j)| j.map_or(unassigned[i], |j| cost[i][j].expect("allowed")))
            .sum()
    }

    #[test]
    fn the_greedy_choice_is_not_the_optimum() {
        // Row 0's best column is 0, but giving it to row 1 saves more in all.
        let cost = [vec![Some(1.0), Some(2.0)], vec![Some(1.5), None]];
        let unassigned = [10.0, 10.0];
        let chosen = assign(2, &unassigned, |i, j| cost[i][j]);
        assert_eq!(chosen, vec![Some(1), Some(0)]);
        // A row whose only pair costs more than leaving it out stays out.
        let chosen = assign(2, &[10.0, 1.0], |i, j| cost[i][j]);
        assert_eq!(chosen, vec![Some(0), None]);
        assert_eq!(
            assign(3, &[], |_, _| Some(0.0)),
            Vec::<Option<usize>>::new()
        );
        assert_eq!(assign(0, &[1.0, 2.0], |_, _| Some(0.0)), vec![None, None]);
        // Savings of any magnitude keep their order: 1e9 and 1e-9 scales alike.
        for unit in [1e-9, 1.0, 1e9] {
            let cost = [
                [Some(1.0 * unit), Some(1.1 * unit)],
                [Some(1.05 * unit), Some(2.0 * unit)],
            ];
            let chosen = assign(2, &[3.0 * unit, 3.0 * unit], |i, j| cost[i][j]);
            assert_eq!(chosen, vec![Some(1), Some(0)], "unit {unit}");
        }
    }

    proptest! {
        #[test]
        fn the_assignment_is_optimal(
            rows in 1usize..5,
            columns in 0usize..5,
            values in proptest::collection::vec(
                proptest::option::weighted(0.7, -5.0f64..20.0), 25),
            unassigned in proptest::collection::vec(0.0f64..15.0, 5),
        ) {
            let cost: Vec<Vec<Option<f64>>> = (0..rows)
                .map(|i| (0..columns).map(|j| values[i * 5 + j]).collect())
                .collect();
            let unassigned = &unassigned[..rows];
            let chosen = assign(columns, unassigned, |i, j| cost[i][j]);
            let mut seen = vec![false; columns];
            for j in chosen.iter().flatten() {
                prop_assert!(!seen[*j], "column {} twice", j);
                seen[*j] = true;
            }
            let got = total(&cost, unassigned, &chosen);
            let best = brute_force(&cost, unassigned);
            prop_assert!((got - best).abs() < 1e-4, "{} vs optimum {}", got, best);
        }
    }
}
