//! Rank statistics for evaluating a learned reward: Pearson, Spearman, Kendall's tau-b, and
//! XIRL's cycle-alignment Kendall's tau between videos.
//!
//! Each function follows scipy's definition (`pearsonr`, `spearmanr` with average ranks,
//! `kendalltau` = tau-b); a constant input has no correlation and gives `None`.
//!
//! ```
//! use virl::stats::{kendall_tau_b, spearman};
//! let t = [0.0, 1.0, 2.0, 3.0];
//! assert_eq!(spearman(&t, &[10.0, 20.0, 30.0, 40.0]), Some(1.0));
//! assert_eq!(kendall_tau_b(&t, &[4.0, 3.0, 2.0, 1.0]), Some(-1.0));
//! assert_eq!(spearman(&t, &[1.0, 1.0, 1.0, 1.0]), None);
//! ```

/// Pearson's correlation of two equal-length samples; `None` when either is constant or
/// they have fewer than two points or different lengths.
pub fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() || a.len() < 2 {
        return None;
    }
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (x - ma, y - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return None;
    }
    Some((sab / (saa * sbb).sqrt()).clamp(-1.0, 1.0))
}

/// Ranks from 1, ties sharing their average rank (scipy's `rankdata(method="average")`).
pub fn average_ranks(x: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
    let mut ranks = vec![0.0; x.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && x[order[end]] == x[order[start]] {
            end += 1;
        }
        let rank = (start + end + 1) as f64 / 2.0; // mean of start+1 ..= end
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        start = end;
    }
    ranks
}

/// Spearman's rank correlation (Pearson's on average ranks).
pub fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    pearson(&average_ranks(a), &average_ranks(b))
}

/// Kendall's tau-b (ties in either sample reduce the denominator, as scipy's `kendalltau`).
pub fn kendall_tau_b(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() || a.len() < 2 {
        return None;
    }
    let (mut concordant, mut discordant, mut ties_a, mut ties_b) = (0i64, 0i64, 0i64, 0i64);
    for i in 0..a.len() {
        for j in i + 1..a.len() {
            use std::cmp::Ordering::Equal;
            match (a[i].total_cmp(&a[j]), b[i].total_cmp(&b[j])) {
                (Equal, Equal) => {}
                (Equal, _) => ties_a += 1,
                (_, Equal) => ties_b += 1,
                (x, y) if x == y => concordant += 1,
                _ => discordant += 1,
            }
        }
    }
    let n_a = (concordant + discordant + ties_a) as f64;
    let n_b = (concordant + discordant + ties_b) as f64;
    if n_a == 0.0 || n_b == 0.0 {
        return None;
    }
    Some(((concordant - discordant) as f64 / (n_a * n_b).sqrt()).clamp(-1.0, 1.0))
}

/// XIRL's alignment score: for every ordered pair of videos `(i, j)`, each frame of `i` (every
/// `stride`-th) is matched to its nearest frame of `j` (every `stride`-th, squared Euclidean
/// distance between embeddings), and Kendall's tau is taken between the frame order of `i` and
/// the order of its matches. Returns the mean over pairs, or `None` with fewer than two videos.
/// `videos[v][k]` is the embedding of frame `k` of video `v`.
pub fn alignment_kendall_tau(videos: &[Vec<Vec<f32>>], stride: usize) -> Option<f64> {
    let stride = stride.max(1);
    let sub: Vec<Vec<&Vec<f32>>> = videos.iter().map(|v| v.iter().step_by(stride).collect()).collect();
    let mut taus = Vec::new();
    for (i, a) in sub.iter().enumerate() {
        for (j, b) in sub.iter().enumerate() {
            if i == j || a.len() < 2 || b.is_empty() {
                continue;
            }
            let matches: Vec<f64> = a
                .iter()
                .map(|x| {
                    let d = |y: &&Vec<f32>| -> f64 {
                        x.iter().zip(y.iter()).map(|(p, q)| f64::from(p - q) * f64::from(p - q)).sum()
                    };
                    let mut best = (0usize, f64::INFINITY);
                    for (k, y) in b.iter().enumerate() {
                        let dk = d(y);
                        if dk < best.1 {
                            best = (k, dk);
                        }
                    }
                    best.0 as f64
                })
                .collect();
            let order: Vec<f64> = (0..a.len()).map(|k| k as f64).collect();
            // A constant match (every frame maps to one frame) has no order: count it as 0.
            taus.push(kendall_tau_b(&order, &matches).unwrap_or(0.0));
        }
    }
    if taus.is_empty() {
        None
    } else {
        Some(taus.iter().sum::<f64>() / taus.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_computed_by_hand_and_by_scipy() {
        // scipy.stats: pearsonr([1,2,3,4,5],[2,1,4,3,5]) = 0.8; spearmanr = 0.8;
        // kendalltau = 0.6 (8 concordant, 2 discordant of 10 pairs).
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [2.0, 1.0, 4.0, 3.0, 5.0];
        assert!((pearson(&a, &b).unwrap() - 0.8).abs() < 1e-12);
        assert!((spearman(&a, &b).unwrap() - 0.8).abs() < 1e-12);
        assert!((kendall_tau_b(&a, &b).unwrap() - 0.6).abs() < 1e-12);
        // ties: kendalltau([1,2,3,4],[1,1,2,3]) = 5 / sqrt(6 * 5) = 0.912870929...
        let t = kendall_tau_b(&[1.0, 2.0, 3.0, 4.0], &[1.0, 1.0, 2.0, 3.0]).unwrap();
        assert!((t - 5.0 / 30f64.sqrt()).abs() < 1e-12, "{t}");
        // spearmanr([1,2,3,4],[1,1,2,3]): ranks (1.5,1.5,3,4) -> 0.9486832980505138
        let s = spearman(&[1.0, 2.0, 3.0, 4.0], &[1.0, 1.0, 2.0, 3.0]).unwrap();
        assert!((s - 0.948_683_298_050_513_8).abs() < 1e-12, "{s}");
        assert_eq!(average_ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    }

    #[test]
    fn degenerate_inputs_have_no_correlation() {
        assert_eq!(pearson(&[1.0], &[2.0]), None);
        assert_eq!(pearson(&[1.0, 2.0], &[3.0]), None);
        assert_eq!(kendall_tau_b(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
    }

    #[test]
    fn alignment_of_identical_and_reversed_videos() {
        let video = |rev: bool, n: usize| -> Vec<Vec<f32>> {
            (0..n).map(|k| vec![if rev { (n - 1 - k) as f32 } else { k as f32 }, 0.0]).collect()
        };
        // two videos moving along the same line align perfectly
        let mut shifted = video(false, 10);
        shifted.iter_mut().for_each(|e| e[1] = 0.3);
        assert_eq!(alignment_kendall_tau(&[video(false, 10), shifted], 1), Some(1.0));
        // a longer video: its last 10 frames all match the short one's last frame (ties)
        let t = alignment_kendall_tau(&[video(false, 10), video(false, 20)], 1).unwrap();
        assert!(t > 0.9 && t < 1.0, "{t}");
        assert_eq!(alignment_kendall_tau(&[video(false, 10), video(true, 10)], 1), Some(-1.0));
        assert_eq!(alignment_kendall_tau(&[video(false, 10)], 1), None);
    }
}
