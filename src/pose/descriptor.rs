//! A person's pose-motion descriptor (retrieval rule `pose_descriptor`, style database 3.0.0), as defined in
//! `training/adamesh_train/pose/descriptor.py`. The style families differ in how the head moves per axis, so the
//! descriptor reads the reference's raw head pose (pitch, yaw, roll degrees, 25 fps), in f64. Each clip is first
//! cut where the pose jumps by more than [`JUMP`] degrees from one frame to the next on some axis (concatenated
//! recordings jump where they meet), and each part is centred on its own mean:
//!
//! - `std`: the population std per axis of the pooled centred frames;
//! - `vel`: the population std of the pooled first differences (clips of at least 2 frames);
//! - `low`: the population std of the pooled 25-frame (1 s) moving averages (clips of at least 25 frames; 0 if
//!   none);
//! - `range`: the mean over the clips of q95 - q5 per axis (numpy's linear quantiles);
//! - `share`: `std` / (sum of the three `std`) (0 if the sum is 0);
//!
//! each value as ln(x + 1e-3), 15 in all, and apart the mean pose of all pooled frames (not logged).

/// The moving-average window of `low`, in frames (1 s at 25 fps).
pub const WINDOW: usize = 25;
/// Added before the logarithm.
pub const EPS: f64 = 1e-3;
/// A frame-to-frame change above this (degrees, on any axis) cuts a clip into parts.
pub const JUMP: f64 = 3.0;
/// The number of descriptor values (5 parts x 3 axes).
pub const DIM: usize = 15;

/// The descriptor of one person's reference pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseDescriptor {
    /// ln(x + 1e-3) of [std, vel, low, range, share], axis by axis within each part.
    pub values: [f64; DIM],
    /// The mean pose of all frames (degrees).
    pub mean: [f64; 3],
}

fn pop_std(rows: &[[f64; 3]]) -> [f64; 3] {
    let mut out = [0.0; 3];
    if rows.is_empty() {
        return out;
    }
    let n = rows.len() as f64;
    for (j, o) in out.iter_mut().enumerate() {
        let mean = rows.iter().map(|r| r[j]).sum::<f64>() / n;
        *o = (rows
            .iter()
            .map(|r| (r[j] - mean) * (r[j] - mean))
            .sum::<f64>()
            / n)
            .sqrt();
    }
    out
}

/// numpy's default (linear) percentile of sorted values at `q` in [0, 1]; `values` is non-empty.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let t = pos - lo as f64;
    let (a, b) = (sorted[lo], sorted[hi]);
    // numpy's _lerp: a + (b - a) t, computed from the upper end for t >= 0.5
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}

/// The parts of a track between frame-to-frame jumps of more than [`JUMP`] degrees on some axis.
pub fn split_at_jumps(clip: &[[f32; 3]]) -> Vec<&[[f32; 3]]> {
    let mut parts = Vec::new();
    let mut start = 0;
    for t in 1..clip.len() {
        let jump = (0..3).any(|j| (clip[t][j] as f64 - clip[t - 1][j] as f64).abs() > JUMP);
        if jump {
            parts.push(&clip[start..t]);
            start = t;
        }
    }
    if start < clip.len() {
        parts.push(&clip[start..]);
    }
    parts
}

impl PoseDescriptor {
    /// The descriptor of the clips `clips` (each [T, 3] degrees); `None` when every clip is empty.
    pub fn from_clips(clips: &[&[[f32; 3]]]) -> Option<PoseDescriptor> {
        let clips: Vec<&[[f32; 3]]> = clips
            .iter()
            .flat_map(|c| split_at_jumps(c))
            .filter(|c| !c.is_empty())
            .collect();
        if clips.is_empty() {
            return None;
        }
        let mut sum = [0.0f64; 3];
        let mut frames = 0usize;
        let mut centred: Vec<Vec<[f64; 3]>> = Vec::with_capacity(clips.len());
        for c in &clips {
            let n = c.len() as f64;
            let mut m = [0.0f64; 3];
            for r in c.iter() {
                for j in 0..3 {
                    m[j] += r[j] as f64;
                    sum[j] += r[j] as f64;
                }
            }
            frames += c.len();
            m.iter_mut().for_each(|v| *v /= n);
            centred.push(
                c.iter()
                    .map(|r| [r[0] as f64 - m[0], r[1] as f64 - m[1], r[2] as f64 - m[2]])
                    .collect(),
            );
        }
        let pooled: Vec<[f64; 3]> = centred.iter().flatten().copied().collect();
        let std = pop_std(&pooled);
        let diffs: Vec<[f64; 3]> = centred
            .iter()
            .flat_map(|c| {
                c.windows(2)
                    .map(|w| [w[1][0] - w[0][0], w[1][1] - w[0][1], w[1][2] - w[0][2]])
            })
            .collect();
        let vel = pop_std(&diffs);
        let averages: Vec<[f64; 3]> = centred
            .iter()
            .flat_map(|c| {
                c.windows(WINDOW).map(|w| {
                    let mut a = [0.0; 3];
                    for r in w {
                        for j in 0..3 {
                            a[j] += r[j];
                        }
                    }
                    a.map(|v| v / WINDOW as f64)
                })
            })
            .collect();
        let low = pop_std(&averages);
        let mut range = [0.0f64; 3];
        for c in &centred {
            for (j, r) in range.iter_mut().enumerate() {
                let mut v: Vec<f64> = c.iter().map(|x| x[j]).collect();
                v.sort_by(f64::total_cmp);
                *r += (quantile(&v, 0.95) - quantile(&v, 0.05)) / centred.len() as f64;
            }
        }
        let total: f64 = std.iter().sum();
        let share = if total > 0.0 {
            std.map(|s| s / total)
        } else {
            [0.0; 3]
        };
        let mut values = [0.0f64; DIM];
        for (k, part) in [std, vel, low, range, share].iter().enumerate() {
            for j in 0..3 {
                values[3 * k + j] = (part[j] + EPS).ln();
            }
        }
        Some(PoseDescriptor {
            values,
            mean: sum.map(|s| s / frames as f64),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptor_follows_the_definition() {
        // yaw a 2-frame square wave of amplitude 1 (std 1; 49 differences, 25 of -2 and 24 of +2), pitch and roll
        // still, mean yaw 5 (the toolkit's test_pose.py uses the same clip).
        let clip: Vec<[f32; 3]> = (0..50)
            .map(|t| [0.0, 5.0 + if t % 2 == 0 { 1.0 } else { -1.0 }, 0.0])
            .collect();
        let d = PoseDescriptor::from_clips(&[&clip]).expect("non-empty");
        let ln = |x: f64| (x + EPS).ln();
        assert!((d.values[1] - ln(1.0)).abs() < 1e-12, "std yaw");
        assert!((d.values[0] - ln(0.0)).abs() < 1e-12, "std pitch");
        let vel = (4.0f64 - 4.0 / (49.0 * 49.0)).sqrt();
        assert!((d.values[4] - ln(vel)).abs() < 1e-12, "vel yaw");
        // 25-frame averages alternate between +1/25 and -1/25
        assert!((d.values[7] - ln(1.0 / 25.0)).abs() < 1e-12, "low yaw");
        assert!((d.values[10] - ln(2.0)).abs() < 1e-12, "range yaw");
        assert!((d.values[13] - ln(1.0)).abs() < 1e-12, "share yaw");
        assert_eq!(d.mean, [0.0, 5.0, 0.0]);
        assert!(PoseDescriptor::from_clips(&[&[]]).is_none());
        // the clip and a copy 10 degrees higher, concatenated, jump once: the same as the two clips apart
        let mut joined = clip.clone();
        joined.extend(clip.iter().map(|r| [r[0] + 10.0, r[1] + 10.0, r[2] + 10.0]));
        assert_eq!(split_at_jumps(&joined).len(), 2);
        let apart = PoseDescriptor::from_clips(&[&clip, &joined[50..]]).expect("non-empty");
        let cut = PoseDescriptor::from_clips(&[&joined]).expect("non-empty");
        assert_eq!(apart, cut);
        assert_eq!(cut.mean, [5.0, 10.0, 5.0]);
    }

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [0.0, 1.0, 2.0, 10.0];
        // numpy.percentile([0, 1, 2, 10], 95) = 8.8, 5 -> 0.15
        assert!((quantile(&v, 0.95) - 8.8).abs() < 1e-12);
        assert!((quantile(&v, 0.05) - 0.15).abs() < 1e-12);
        assert_eq!(quantile(&[3.0], 0.5), 3.0);
    }
}
