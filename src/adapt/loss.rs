//! `expression_loss` and `sealed_mask` of `training/adamesh_train/expression/train.py`: L1 + L2 on the weights,
//! L1 + L2 on their frame-to-frame velocity, and (lip weight > 0) the lip term: L1 + L2 of the lip gap
//! (jawOpen - mouthClose, prediction vs truth) on every frame weighted 1 + bilabial_weight on the sealed frames
//! (normalised by the weight sum), plus L1 + L2 of the lip-closing channels on the sealed frames.

use super::model::N_OUT;
use super::AdaptError;
use crate::arkit::idx::{JAW_OPEN, MOUTH_CLOSE};
use candle_core::{Device, Tensor};

/// Channels that seal the lips (`LIP_CLOSING`): mouthClose, mouthPressLeft/Right, mouthRollLower/Upper.
pub const LIP_CLOSING: [u32; 5] = [18, 35, 36, 31, 32];

/// The loss parts of one step (as the toolkit's `parts`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parts {
    pub loss: f32,
    pub l1: f32,
    pub l2: f32,
    pub vel: f32,
    pub lip: Option<f32>,
}

/// Frames of a face track (rows of 52) where the lips are actively sealed: jawOpen - mouthClose <= 0.02 and
/// mouthClose >= 0.03 (computed in f32, as the toolkit does).
pub fn sealed_mask(track: &[f32]) -> Vec<bool> {
    track
        .chunks_exact(N_OUT)
        .map(|f| f[JAW_OPEN] - f[MOUTH_CLOSE] <= 0.02 && f[MOUTH_CLOSE] >= 0.03)
        .collect()
}

fn l1_l2(e: &Tensor) -> Result<(Tensor, Tensor), AdaptError> {
    Ok((e.abs()?.mean_all()?, e.sqr()?.mean_all()?))
}

/// pred, target [B, T, 52]; mask [B, T] (1.0 on sealed frames). Returns the loss (scalar tensor) and its parts.
pub fn expression_loss(
    pred: &Tensor,
    target: &Tensor,
    mask: &Tensor,
    lip_weight: f64,
    bilabial_weight: f64,
) -> Result<(Tensor, Parts), AdaptError> {
    let t = pred.dim(1)?;
    let (l1, l2) = l1_l2(&(pred - target)?)?;
    let dp = (pred.narrow(1, 1, t - 1)? - pred.narrow(1, 0, t - 1)?)?;
    let dt = (target.narrow(1, 1, t - 1)? - target.narrow(1, 0, t - 1)?)?;
    let (v1, v2) = l1_l2(&(dp - dt)?)?;
    let vel = (v1 + v2)?;
    let mut loss = ((&l1 + &l2)? + &vel)?;
    let mut lip_v = None;
    if lip_weight > 0.0 {
        let gap = |x: &Tensor| -> Result<Tensor, AdaptError> {
            Ok((x.narrow(2, JAW_OPEN, 1)? - x.narrow(2, MOUTH_CLOSE, 1)?)?.squeeze(2)?)
        };
        let e = (gap(pred)? - gap(target)?)?;
        let w = ((mask * bilabial_weight)? + 1.0)?;
        let g = ((e.abs()? + e.sqr()?)? * &w)?
            .sum_all()?
            .broadcast_div(&w.sum_all()?)?;
        let nb = mask.sum_all()?.to_scalar::<f32>()?.max(1.0);
        let idx = Tensor::new(&LIP_CLOSING, &Device::Cpu)?;
        let ec = (pred.index_select(&idx, 2)? - target.index_select(&idx, 2)?)?;
        let per = (ec.abs()? + ec.sqr()?)?.mean(2)?;
        let close = ((per * mask)?.sum_all()? / f64::from(nb))?;
        let lip = (g + close)?;
        lip_v = Some(lip.to_scalar::<f32>()?);
        loss = (loss + (lip * lip_weight)?)?;
    }
    let parts = Parts {
        loss: loss.to_scalar::<f32>()?,
        l1: l1.to_scalar::<f32>()?,
        l2: l2.to_scalar::<f32>()?,
        vel: vel.to_scalar::<f32>()?,
        lip: lip_v,
    };
    Ok((loss, parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lip_closing_channels_are_the_toolkits_names() {
        let names = [
            "mouthClose",
            "mouthPressLeft",
            "mouthPressRight",
            "mouthRollLower",
            "mouthRollUpper",
        ];
        for (&i, n) in LIP_CLOSING.iter().zip(names) {
            assert_eq!(crate::arkit::index_of(n), Some(i as usize), "{n}");
        }
    }

    #[test]
    fn sealed_frames_need_a_closed_gap_and_a_pressed_mouth() {
        let frame = |jaw: f32, close: f32| {
            let mut f = [0.0f32; N_OUT];
            f[JAW_OPEN] = jaw;
            f[MOUTH_CLOSE] = close;
            f
        };
        let t: Vec<f32> = [
            frame(0.21, 0.2),  // sealed
            frame(0.3, 0.2),   // open
            frame(0.01, 0.01), // rest face, not pressed
        ]
        .concat();
        assert_eq!(sealed_mask(&t), [true, false, false]);
    }
}
