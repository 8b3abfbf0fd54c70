//! The semantic-aware pose style matrix (AdaMesh eq. 3), the style database and L1 retrieval, as defined in
//! `training/adamesh_train/pose/style.py`:
//!
//! 1. N = min(encoder frames / 2, pose frames) / w codes; pose frames [0, N w), encoder frames [0, 2 N w).
//! 2. Encoder frame t's cluster: argmin over the 512 centroids of the squared Euclidean distance (f64,
//!    lowest index on ties).
//! 3. VQ-encoder latent n (continuous, before quantisation) covers encoder frames [2 n w, 2 (n+1) w); its label is
//!    the mode of their clusters (ties: lowest cluster id).
//! 4. Style matrix: the mean latent per observed cluster (clusters ascending, with counts).
//! 5. Distance to an entry: mean over the clusters observed in both of the row L1 distance; no common cluster =
//!    infinite. Retrieval = argmin (lowest index on ties); if every distance is infinite, the L1 distance of
//!    the count-weighted mean latents decides.
//! 6. Database 1.1.0 / 2.0.0, rule `matrix+dynamics`: latent dynamics L1 / median + step 5 / median.
//! 7. Database 3.0.0, rule `pose_descriptor`: the raw-pose motion descriptor ([`super::descriptor`]), scaled L1,
//!    plus optional mean-pose and style-matrix terms ([`StyleDb::descriptor_scores`]).

use super::descriptor::{PoseDescriptor, DIM as DESC_DIM};
use crate::container::{Container, ContainerError, MAX_CONTAINER_BYTES};
use crate::safe_io::{self, SafeIoError};
use std::path::{Path, PathBuf};

pub const N_CLUSTERS: usize = 512;

/// The largest k-means `.npy` read: 64 MiB (the shipped 512 x 256 centroids are 512 KiB).
pub const MAX_NPY_BYTES: u64 = 64 << 20;

#[derive(Debug, thiserror::Error)]
pub enum StyleError {
    #[error(transparent)]
    Container(#[from] ContainerError),
    #[error(transparent)]
    File(#[from] SafeIoError),
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

fn invalid(path: &Path, reason: impl Into<String>) -> StyleError {
    StyleError::Invalid {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A float32 `.npy` file of rank 2 (the k-means centroids), read with `ndarray-npy`: either byte order and
/// either memory order; values in row-major order. The header's shape is checked against the file's size
/// before anything is allocated. Only a regular file of at most [`MAX_NPY_BYTES`] is read (a FIFO or a device
/// is refused at once).
pub fn read_npy_f32_2d(path: &Path) -> Result<(usize, usize, Vec<f32>), StyleError> {
    use ndarray_npy::ReadNpyExt;
    let raw = safe_io::read_regular(path, MAX_NPY_BYTES)?;
    let mut rest = raw.as_slice();
    let header = ndarray_npy::npy::header::Header::from_reader(&mut rest)
        .map_err(|e| invalid(path, format!("not a readable .npy file: {e}")))?;
    let descr = header.type_descriptor.to_string();
    if !matches!(descr.trim_matches(['\'', '"']), "<f4" | ">f4") {
        return Err(invalid(
            path,
            format!("expected float32 values, the .npy dtype is {descr}"),
        ));
    }
    let dims = header.shape.clone();
    if dims.len() != 2 {
        return Err(invalid(
            path,
            format!("expected a rank-2 array, the .npy shape is {dims:?}"),
        ));
    }
    let expected = dims[0].checked_mul(dims[1]).and_then(|n| n.checked_mul(4));
    if expected != Some(rest.len()) {
        return Err(invalid(
            path,
            format!(
                "data size does not match the shape {dims:?} ({} data bytes)",
                rest.len()
            ),
        ));
    }
    let a = ndarray::Array2::<f32>::read_npy(raw.as_slice())
        .map_err(|e| invalid(path, format!("unreadable .npy data: {e}")))?;
    Ok((dims[0], dims[1], a.iter().copied().collect()))
}

/// The speech encoder's k-means centroids.
pub struct Clusters {
    pub dim: usize,
    centroids: Vec<f64>,
    norms: Vec<f64>,
}

impl Clusters {
    pub fn load(path: &Path, feature_dim: usize) -> Result<Clusters, StyleError> {
        let (k, d, v) = read_npy_f32_2d(path)?;
        if k != N_CLUSTERS || d != feature_dim {
            return Err(invalid(
                path,
                format!("centroids are [{k}, {d}], expected [{N_CLUSTERS}, {feature_dim}] for this speech encoder"),
            ));
        }
        Ok(Self::from_values(d, v))
    }

    pub fn from_values(dim: usize, v: Vec<f32>) -> Clusters {
        let centroids: Vec<f64> = v.into_iter().map(f64::from).collect();
        let norms = centroids
            .chunks_exact(dim)
            .map(|c| c.iter().map(|x| x * x).sum())
            .collect();
        Clusters {
            dim,
            centroids,
            norms,
        }
    }

    /// Nearest centroid of one feature frame (same arithmetic as the toolkit: |x|^2 - 2 x.c + |c|^2 in f64).
    pub fn assign(&self, frame: &[f32]) -> usize {
        let x: Vec<f64> = frame.iter().map(|&v| v as f64).collect();
        let xx: f64 = x.iter().map(|v| v * v).sum();
        let mut best = (f64::INFINITY, 0usize);
        for (k, c) in self.centroids.chunks_exact(self.dim).enumerate() {
            let dot: f64 = x.iter().zip(c).map(|(a, b)| a * b).sum();
            let d = xx - 2.0 * dot + self.norms[k];
            if d < best.0 {
                best = (d, k);
            }
        }
        best.1
    }
}

/// A sparse style matrix: observed clusters ascending, their mean latents [M, dz], latent counts.
#[derive(Debug, Clone, PartialEq)]
pub struct StyleMatrix {
    pub dz: usize,
    pub clusters: Vec<i64>,
    pub vectors: Vec<f32>,
    pub counts: Vec<i64>,
}

/// Labels of each code's latent: the mode of its 2w frame clusters (ties: lowest id).
pub fn latent_labels(frame_clusters: &[usize], n_codes: usize, w: usize) -> Vec<usize> {
    (0..n_codes)
        .map(|n| {
            let mut count = [0u32; N_CLUSTERS];
            for &c in frame_clusters.iter().skip(2 * w * n).take(2 * w) {
                count[c.min(N_CLUSTERS - 1)] += 1;
            }
            let mut best = 0;
            for (k, &c) in count.iter().enumerate() {
                if c > count[best] {
                    best = k;
                }
            }
            best
        })
        .collect()
}

impl StyleMatrix {
    /// Eq. 3 from latents [N, dz] and their labels.
    pub fn from_latents(latents: &[f32], labels: &[usize], dz: usize) -> StyleMatrix {
        let mut sums = vec![0.0f64; N_CLUSTERS * dz];
        let mut counts = vec![0i64; N_CLUSTERS];
        for (n, &k) in labels.iter().enumerate() {
            counts[k] += 1;
            for j in 0..dz {
                sums[k * dz + j] += latents[n * dz + j] as f64;
            }
        }
        let mut m = StyleMatrix {
            dz,
            clusters: Vec::new(),
            vectors: Vec::new(),
            counts: Vec::new(),
        };
        for k in 0..N_CLUSTERS {
            if counts[k] > 0 {
                m.clusters.push(k as i64);
                m.counts.push(counts[k]);
                for j in 0..dz {
                    m.vectors.push((sums[k * dz + j] / counts[k] as f64) as f32);
                }
            }
        }
        m
    }

    fn mean(&self) -> Vec<f64> {
        let mut m = vec![0.0f64; self.dz];
        let total: i64 = self.counts.iter().sum();
        for (row, &c) in self.vectors.chunks_exact(self.dz).zip(&self.counts) {
            for (acc, &v) in m.iter_mut().zip(row) {
                *acc += v as f64 * c as f64;
            }
        }
        m.iter_mut().for_each(|v| *v /= total.max(1) as f64);
        m
    }
}

/// Distance between two sparse matrices (see the module docs); `None` = no common cluster.
pub fn distance(q: &StyleMatrix, e_clusters: &[i64], e_vectors: &[f32], dz: usize) -> Option<f64> {
    let (mut i, mut j, mut n, mut sum) = (0usize, 0usize, 0usize, 0.0f64);
    while i < q.clusters.len() && j < e_clusters.len() {
        match q.clusters[i].cmp(&e_clusters[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                let a = &q.vectors[i * dz..(i + 1) * dz];
                let b = &e_vectors[j * dz..(j + 1) * dz];
                sum += a
                    .iter()
                    .zip(b)
                    .map(|(x, y)| (*x as f64 - *y as f64).abs())
                    .sum::<f64>();
                n += 1;
                i += 1;
                j += 1;
            }
        }
    }
    (n > 0).then(|| sum / n as f64)
}

/// A person's pose dynamics (toolkit `pose/style.py` step 7) from one clip's latents [N, dz]: the population
/// std of each latent dimension over time, then the mean |z_n - z_(n-1)| (0 when N < 2); 2 dz values.
pub fn dynamics(latents: &[f32], dz: usize) -> Vec<f64> {
    let n = latents.len() / dz.max(1);
    let mut out = vec![0.0f64; 2 * dz];
    if n == 0 {
        return out;
    }
    for j in 0..dz {
        let col = || (0..n).map(|t| latents[t * dz + j] as f64);
        let mean = col().sum::<f64>() / n as f64;
        out[j] = (col().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64).sqrt();
        if n > 1 {
            out[dz + j] = (1..n)
                .map(|t| (latents[t * dz + j] as f64 - latents[(t - 1) * dz + j] as f64).abs())
                .sum::<f64>()
                / (n - 1) as f64;
        }
    }
    out
}

/// The index of the smallest score (the lowest index on ties; 0 for no scores).
fn argmin(scores: &[f64]) -> usize {
    let mut best = 0;
    for (i, &s) in scores.iter().enumerate() {
        if s < scores[best] {
            best = i;
        }
    }
    best
}

/// numpy's median (the mean of the two middle values for an even count); `None` for no values.
fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.to_vec();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Rule `matrix+dynamics` (toolkit step 8): per entry a_i / median(a) + b_i / median(finite b), where a is the
/// dynamics L1 and b the style-matrix distance (`None` = no common cluster = +inf); a alone when no b is finite.
pub fn combined_scores(a: &[f64], b: &[Option<f64>]) -> Vec<f64> {
    let sa = median(a).unwrap_or(1.0).max(1e-12);
    let finite: Vec<f64> = b.iter().flatten().copied().collect();
    match median(&finite) {
        None => a.iter().map(|x| x / sa).collect(),
        Some(mb) => {
            let sb = mb.max(1e-12);
            a.iter()
                .zip(b)
                .map(|(x, y)| y.map_or(f64::INFINITY, |y| x / sa + y / sb))
                .collect()
        }
    }
}

/// What a retrieval found: the entry, the style-matrix distances, and the combined scores where the database's
/// rule uses them.
#[derive(Debug, Clone)]
pub struct Retrieved {
    pub index: usize,
    pub distances: Vec<Option<f64>>,
    pub scores: Option<Vec<f64>>,
    /// The rule that chose `index`: "pose_descriptor", "matrix+dynamics" or "matrix".
    pub rule: &'static str,
}

/// Rule `pose_descriptor` (database 3.0.0, toolkit `pose/style.py` steps 9-10): per entry its descriptor and
/// mean pose, the robust scales of the 15 + 3 values and the weights [w_mean, w_matrix].
struct DescriptorRule {
    descriptor: Vec<f32>,
    mean_pose: Vec<f32>,
    scale: Vec<f32>,
    w_mean: f64,
    w_matrix: f64,
}

/// The pose style database (`pose_styles.amdb`).
pub struct StyleDb {
    pub path: PathBuf,
    pub dz: usize,
    pub style_dim: usize,
    offsets: Vec<i64>,
    clusters: Vec<i64>,
    vectors: Vec<f32>,
    counts: Vec<i64>,
    embeddings: Vec<f32>,
    /// Per entry [2 dz] (database 1.1.0, rule `matrix+dynamics`); empty for a 1.0.0 database.
    dynamics: Vec<f32>,
    /// Database 3.0.0 (rule `pose_descriptor`); `None` before.
    descriptor: Option<DescriptorRule>,
    pub family: Vec<i64>,
    pub families: Vec<String>,
    pub sha256: String,
}

impl StyleDb {
    /// Reads the database at `path`: a regular file of at most [`MAX_CONTAINER_BYTES`] (a FIFO or a device is
    /// refused at once), checked for consistency.
    pub fn load(path: &Path) -> Result<StyleDb, StyleError> {
        let raw = safe_io::read_regular(path, MAX_CONTAINER_BYTES)?;
        let sha256 = crate::model::manifest::sha256_hex(&raw);
        let c = Container::parse(path, &raw)?;
        let (_, offsets) = c.i64("offsets")?;
        let (_, clusters) = c.i64("clusters")?;
        let (vshape, vectors) = c.f32("vectors")?;
        let (_, counts) = c.i64("counts")?;
        let (eshape, embeddings) = c.f32("embeddings")?;
        let dz = vshape.get(1).copied().unwrap_or(0);
        let style_dim = eshape.get(1).copied().unwrap_or(0);
        let n = offsets.len().saturating_sub(1);
        let m = clusters.len();
        let ok = n > 0
            && dz > 0
            && style_dim > 0
            && offsets[0] == 0
            && offsets.windows(2).all(|w| w[0] <= w[1])
            && offsets[n] as usize == m
            && vectors.len() == m * dz
            && counts.len() == m
            && embeddings.len() == n * style_dim
            && clusters
                .iter()
                .all(|&k| (0..N_CLUSTERS as i64).contains(&k));
        if !ok {
            return Err(invalid(
                path,
                "inconsistent database (offsets, clusters, vectors, counts, embeddings)",
            ));
        }
        let dynamics = if c.has("dynamics") {
            let (shape, v) = c.f32("dynamics")?;
            if shape != [n, 2 * dz] {
                return Err(invalid(
                    path,
                    format!("dynamics has shape {shape:?}, expected [{n}, {}]", 2 * dz),
                ));
            }
            v.to_vec()
        } else {
            Vec::new()
        };
        let descriptor = if c.has("descriptor") {
            let (dshape, d) = c.f32("descriptor")?;
            let (mshape, m) = c.f32("mean_pose")?;
            let (sshape, sc) = c.f32("descriptor_scale")?;
            let (wshape, w) = c.f32("descriptor_weights")?;
            let ok = dshape == [n, DESC_DIM]
                && mshape == [n, 3]
                && sshape == [DESC_DIM + 3]
                && wshape == [2]
                && sc.iter().all(|v| v.is_finite() && *v > 0.0)
                && w.iter().all(|v| v.is_finite() && *v >= 0.0)
                && d.iter().chain(m).all(|v| v.is_finite());
            if !ok {
                return Err(invalid(
                    path,
                    format!(
                        "inconsistent pose descriptors: descriptor {dshape:?}, mean_pose {mshape:?}, \
                         descriptor_scale {sshape:?}, descriptor_weights {wshape:?} (expected [{n}, {DESC_DIM}], \
                         [{n}, 3], [{}], [2], finite, scales > 0, weights >= 0)",
                        DESC_DIM + 3
                    ),
                ));
            }
            Some(DescriptorRule {
                descriptor: d.to_vec(),
                mean_pose: m.to_vec(),
                scale: sc.to_vec(),
                w_mean: w[0] as f64,
                w_matrix: w[1] as f64,
            })
        } else {
            None
        };
        let family = if c.has("family") {
            c.i64("family")?.1.to_vec()
        } else {
            Vec::new()
        };
        // `families`: a JSON array or a comma-separated string of the style family names.
        let families = match c.meta.get("families") {
            Some(serde_json::Value::Array(a)) => a
                .iter()
                .filter_map(|x| x.as_str().map(str::to_string))
                .collect(),
            Some(serde_json::Value::String(s)) => {
                s.split(',').map(|x| x.trim().to_string()).collect()
            }
            _ => Vec::new(),
        };
        Ok(StyleDb {
            path: path.to_path_buf(),
            dz,
            style_dim,
            offsets: offsets.to_vec(),
            clusters: clusters.to_vec(),
            vectors: vectors.to_vec(),
            counts: counts.to_vec(),
            embeddings: embeddings.to_vec(),
            dynamics,
            descriptor,
            family,
            families,
            sha256,
        })
    }

    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn embedding(&self, i: usize) -> &[f32] {
        &self.embeddings[i * self.style_dim..(i + 1) * self.style_dim]
    }

    fn entry(&self, i: usize) -> StyleMatrix {
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        StyleMatrix {
            dz: self.dz,
            clusters: self.clusters[a..b].to_vec(),
            vectors: self.vectors[a * self.dz..b * self.dz].to_vec(),
            counts: self.counts[a..b].to_vec(),
        }
    }

    /// Whether the database stores dynamics (rule `matrix+dynamics`).
    pub fn has_dynamics(&self) -> bool {
        !self.dynamics.is_empty()
    }

    /// Whether the database stores pose descriptors (rule `pose_descriptor`, 3.0.0).
    pub fn has_descriptor(&self) -> bool {
        self.descriptor.is_some()
    }

    /// Rule `pose_descriptor`, toolkit step 10: per entry the mean scaled L1 between the query's and the entry's
    /// descriptor. `None` for a database without descriptors.
    pub fn descriptor_distances(&self, q: &PoseDescriptor) -> Option<Vec<f64>> {
        let r = self.descriptor.as_ref()?;
        Some(
            r.descriptor
                .chunks_exact(DESC_DIM)
                .map(|e| {
                    e.iter()
                        .zip(&q.values)
                        .zip(&r.scale[..DESC_DIM])
                        .map(|((e, q), s)| (*e as f64 - q).abs() / *s as f64)
                        .sum::<f64>()
                        / DESC_DIM as f64
                })
                .collect(),
        )
    }

    /// Rule `pose_descriptor`, toolkit step 11: per entry [`StyleDb::descriptor_distances`], plus w_mean x the
    /// mean scaled L1 of the mean poses, plus w_matrix x the style-matrix distance over the median of the finite
    /// ones (+inf where there is no common cluster; the term is left out when w_matrix is 0 or no distance is
    /// finite). `None` for a database without descriptors.
    pub fn descriptor_scores(
        &self,
        q: &PoseDescriptor,
        distances: &[Option<f64>],
    ) -> Option<Vec<f64>> {
        let r = self.descriptor.as_ref()?;
        let a = self.descriptor_distances(q)?;
        let finite: Vec<f64> = distances.iter().flatten().copied().collect();
        let matrix_scale = median(&finite).map(|m| m.max(1e-12));
        let scores = a
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                let mut c = a;
                if r.w_mean > 0.0 {
                    let m = &r.mean_pose[i * 3..(i + 1) * 3];
                    c += r.w_mean
                        * m.iter()
                            .zip(&q.mean)
                            .zip(&r.scale[DESC_DIM..])
                            .map(|((e, q), s)| (*e as f64 - q).abs() / *s as f64)
                            .sum::<f64>()
                        / 3.0;
                }
                if let (true, Some(sb)) = (r.w_matrix > 0.0, matrix_scale) {
                    c += distances
                        .get(i)
                        .copied()
                        .flatten()
                        .map_or(f64::INFINITY, |b| r.w_matrix * b / sb);
                }
                c
            })
            .collect();
        Some(scores)
    }

    /// Rule `pose_descriptor` (toolkit steps 10-11): the family of the entry nearest by descriptor, then the
    /// entry of that family with the lowest score (all entries when the database stores no families); lowest
    /// index on ties. `None` for a database without descriptors.
    fn retrieve_by_descriptor(
        &self,
        q: &PoseDescriptor,
        distances: &[Option<f64>],
    ) -> Option<(usize, Vec<f64>)> {
        let scores = self.descriptor_scores(q, distances)?;
        if self.family.len() != self.len() {
            return Some((argmin(&scores), scores));
        }
        let nearest = argmin(&self.descriptor_distances(q)?);
        let family = self.family[nearest];
        let mut best: Option<usize> = None;
        for (i, &s) in scores.iter().enumerate() {
            if self.family[i] == family && best.is_none_or(|b| s < scores[b]) {
                best = Some(i);
            }
        }
        Some((best.unwrap_or(nearest), scores))
    }

    /// The database's rule: `pose_descriptor` when it stores descriptors and `q_descriptor` is given, else
    /// `matrix+dynamics` when it stores dynamics (`q_dynamics` from [`dynamics`]), else the style-matrix rule
    /// alone ([`StyleDb::retrieve`]).
    pub fn retrieve_by_rule(
        &self,
        q: &StyleMatrix,
        q_dynamics: &[f64],
        q_descriptor: Option<&PoseDescriptor>,
    ) -> Retrieved {
        let (index, distances) = self.retrieve(q);
        if let Some((index, scores)) =
            q_descriptor.and_then(|d| self.retrieve_by_descriptor(d, &distances))
        {
            return Retrieved {
                index,
                distances,
                scores: Some(scores),
                rule: "pose_descriptor",
            };
        }
        if !self.has_dynamics() || q_dynamics.len() != 2 * self.dz {
            return Retrieved {
                index,
                distances,
                scores: None,
                rule: "matrix",
            };
        }
        let a: Vec<f64> = self
            .dynamics
            .chunks_exact(2 * self.dz)
            .map(|e| {
                e.iter()
                    .zip(q_dynamics)
                    .map(|(e, q)| (*e as f64 - q).abs())
                    .sum()
            })
            .collect();
        let scores = combined_scores(&a, &distances);
        Retrieved {
            index: argmin(&scores),
            distances,
            scores: Some(scores),
            rule: "matrix+dynamics",
        }
    }

    /// The nearest entry to `q` by the style-matrix rule alone and every distance (`None` = no common cluster).
    pub fn retrieve(&self, q: &StyleMatrix) -> (usize, Vec<Option<f64>>) {
        let d: Vec<Option<f64>> = (0..self.len())
            .map(|i| {
                let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
                distance(
                    q,
                    &self.clusters[a..b],
                    &self.vectors[a * self.dz..b * self.dz],
                    self.dz,
                )
            })
            .collect();
        let mut best: Option<(f64, usize)> = None;
        for (i, v) in d.iter().enumerate() {
            if let Some(v) = *v {
                if best.is_none_or(|(b, _)| v < b) {
                    best = Some((v, i));
                }
            }
        }
        if let Some((_, i)) = best {
            return (i, d);
        }
        let qm = q.mean();
        let mut fb = (f64::INFINITY, 0usize);
        for i in 0..self.len() {
            let em = self.entry(i).mean();
            let l1: f64 = qm.iter().zip(&em).map(|(a, b)| (a - b).abs()).sum();
            if l1 < fb.0 {
                fb = (l1, i);
            }
        }
        (fb.1, d)
    }

    /// The default style when no profile gives one: the entry whose embedding is nearest (L1) to the mean
    /// embedding of the database (an average style that the model has seen).
    pub fn default_entry(&self) -> usize {
        let n = self.len();
        let e = self.style_dim;
        let mut mean = vec![0.0f64; e];
        for i in 0..n {
            for (m, v) in mean.iter_mut().zip(self.embedding(i)) {
                *m += *v as f64 / n as f64;
            }
        }
        let mut best = (f64::INFINITY, 0usize);
        for i in 0..n {
            let d: f64 = mean
                .iter()
                .zip(self.embedding(i))
                .map(|(m, v)| (m - *v as f64).abs())
                .sum();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn style_matrix_and_distance_follow_the_definition() {
        // 3 latents (dz 2) labelled 5, 2, 5.
        let m = StyleMatrix::from_latents(&[1.0, 2.0, 10.0, 0.0, 3.0, 4.0], &[5, 2, 5], 2);
        assert_eq!(m.clusters, vec![2, 5]);
        assert_eq!(m.vectors, vec![10.0, 0.0, 2.0, 3.0]);
        assert_eq!(m.counts, vec![1, 2]);
        // Entry with clusters 5 and 9: only 5 is common.
        let d = distance(&m, &[5, 9], &[0.0, 0.0, 100.0, 100.0], 2).unwrap();
        assert!((d - 5.0).abs() < 1e-12);
        assert!(distance(&m, &[7], &[0.0, 0.0], 2).is_none());
    }

    #[test]
    fn dynamics_and_combined_scores_follow_the_definition() {
        // 3 latents, dz 1: values 0, 2, 1 -> std sqrt(2/3), mean |delta| (2 + 1) / 2.
        let d = dynamics(&[0.0, 2.0, 1.0], 1);
        assert!((d[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((d[1] - 1.5).abs() < 1e-12);
        assert_eq!(dynamics(&[4.0, 5.0], 2), vec![0.0, 0.0, 0.0, 0.0]);
        // medians: a -> 2 (odd count), finite b -> (1 + 3) / 2 = 2 (even count).
        let s = combined_scores(&[1.0, 2.0, 4.0], &[Some(1.0), None, Some(3.0)]);
        assert!((s[0] - 1.0).abs() < 1e-12);
        assert!(s[1].is_infinite());
        assert!((s[2] - 3.5).abs() < 1e-12);
        // no finite matrix distance: dynamics alone.
        let s = combined_scores(&[1.0, 3.0], &[None, None]);
        assert_eq!(s, vec![0.5, 1.5]);
    }

    /// A .npy file (format 1.0) with the given header dict and data bytes.
    fn npy(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut h = dict.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn npy_reader_checks_dtype_shape_and_size() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.npy");
        let read = |bytes: &[u8]| {
            std::fs::write(&p, bytes).unwrap();
            read_npy_f32_2d(&p).map_err(|e| e.to_string())
        };
        let v: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let c = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
        assert_eq!(
            read(&npy(c, &v)).unwrap(),
            (2, 3, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
        );
        // Fortran order: the same values, read back in row-major order.
        let f = "{'descr': '<f4', 'fortran_order': True, 'shape': (3, 2), }";
        assert_eq!(
            read(&npy(f, &v)).unwrap(),
            (3, 2, vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0])
        );
        let e = read(&npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (3, 1), }",
            &v,
        ))
        .unwrap_err();
        assert!(e.contains("float32") && e.contains("<f8"), "{e}");
        let e = read(&npy(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (6,), }",
            &v,
        ))
        .unwrap_err();
        assert!(e.contains("rank-2"), "{e}");
        let e = read(&npy(c, &v[..20])).unwrap_err();
        assert!(e.contains("does not match the shape"), "{e}");
        // A hostile shape is refused before anything is allocated.
        let e = read(&npy(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (4611686018427387904, 4), }",
            &v,
        ))
        .unwrap_err();
        assert!(e.contains("does not match the shape"), "{e}");
        let e = read(b"RIFF0000WAVEfmt ").unwrap_err();
        assert!(e.contains("not a readable .npy"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn loaders_read_only_regular_files() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        for p in [fifo.as_path(), Path::new("/dev/zero")] {
            let e = StyleDb::load(p).err().unwrap().to_string();
            assert!(e.contains("not a regular file"), "{e}");
            let e = Clusters::load(p, 256).err().unwrap().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
        let big = dir.path().join("big.npy");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_NPY_BYTES + 1)
            .unwrap();
        let e = read_npy_f32_2d(&big).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
    }

    #[test]
    fn mode_labels_take_the_lowest_id_on_ties() {
        // w = 2: 4 frames per code.
        let labels = latent_labels(&[7, 3, 7, 3, 1, 1, 1, 9], 2, 2);
        assert_eq!(labels, vec![3, 1]);
    }
}
