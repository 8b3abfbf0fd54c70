//! Checks of an adaptation reference and its alignment (the toolkit's `D.align`): the speech and the face track
//! must be one recording (lengths within [`MAX_LENGTH_MISMATCH_S`], trimmed to the shorter), at least
//! [`MIN_REFERENCE_S`] long, and the speech must not be silence only. Values and columns of the track itself
//! are checked when it is read ([`crate::track::Track::read`]: missing face columns, NaN or out-of-range
//! weights, other frame rates resampled to 25 fps).

use super::model::N_OUT;
use super::train::Reference;
use super::AdaptError;
use crate::track::Track;

/// The shortest reference accepted, in seconds (after trimming).
pub const MIN_REFERENCE_S: f64 = 3.0;
/// The largest difference between the speech's and the track's lengths that is trimmed away; beyond it they are
/// taken for different recordings.
pub const MAX_LENGTH_MISMATCH_S: f64 = 0.5;
/// Speech whose loudest 20 ms window stays under this RMS (-50 dBFS) is silence.
pub const SILENCE_RMS: f32 = 0.003_162;

/// Refuses silence: no 20 ms window of `audio16k` with an RMS of [`SILENCE_RMS`] or more.
pub fn check_not_silent(audio16k: &[f32]) -> Result<(), AdaptError> {
    let loudest = audio16k
        .chunks(320)
        .map(|w| (w.iter().map(|x| x * x).sum::<f32>() / w.len() as f32).sqrt())
        .fold(0f32, f32::max);
    if loudest < SILENCE_RMS {
        return Err(AdaptError::Reference(format!(
            "the reference audio is silence only (loudest 20 ms at {:.0} dBFS, speech needs above -50 dBFS); \
             record yourself speaking for about 10 s",
            20.0 * loudest.max(1e-10).log10()
        )));
    }
    Ok(())
}

/// Checks the lengths of the speech (`audio_s`) and the track (`track_s`), in seconds: within
/// [`MAX_LENGTH_MISMATCH_S`] of each other and the shorter at least [`MIN_REFERENCE_S`].
pub fn check_lengths(audio_s: f64, track_s: f64) -> Result<(), AdaptError> {
    let diff = audio_s - track_s;
    if diff.abs() > MAX_LENGTH_MISMATCH_S {
        let (longer, shorter) = if diff > 0.0 {
            ("audio", "track")
        } else {
            ("track", "audio")
        };
        return Err(AdaptError::Reference(format!(
            "the audio is {audio_s:.2} s and the track {track_s:.2} s: the {longer} is {:.2} s longer than the \
             {shorter} (at most {MAX_LENGTH_MISMATCH_S} s is trimmed); use the audio and the track of one \
             recording",
            diff.abs()
        )));
    }
    short(audio_s.min(track_s))
}

fn short(secs: f64) -> Result<(), AdaptError> {
    if secs < MIN_REFERENCE_S {
        return Err(AdaptError::Reference(format!(
            "the reference is {secs:.2} s long; at least {MIN_REFERENCE_S} s is needed (about 10 s is best)"
        )));
    }
    Ok(())
}

/// Aligns encoder features (`feature_dim` wide, 50 Hz, of `audio_s` seconds of speech) with the track: lengths
/// within 0.5 s are trimmed to the shorter, as the toolkit's `align` does; a larger difference or a reference
/// under 3 s is an error saying so. Also returns a note when something was trimmed.
pub fn align(
    features: &[f32],
    feature_dim: usize,
    audio_s: f64,
    track: &Track,
) -> Result<(Reference, Option<String>), AdaptError> {
    let track_s = track.len() as f64 / crate::track::FPS;
    check_lengths(audio_s, track_s)?;
    let diff = audio_s - track_s;
    let feature_frames = features.len() / feature_dim.max(1);
    let n = (feature_frames / 2).min(track.len());
    let secs = n as f64 / crate::track::FPS;
    short(secs)?;
    let note = (diff.abs() >= 0.04).then(|| {
        format!(
            "audio {audio_s:.2} s and track {track_s:.2} s differ by {:.2} s: trimmed to {secs:.2} s",
            diff.abs()
        )
    });
    let mut t = Vec::with_capacity(n * N_OUT);
    for w in &track.weights[..n] {
        t.extend_from_slice(w);
    }
    Ok((
        Reference {
            features: features[..2 * n * feature_dim].to_vec(),
            feature_dim,
            track: t,
        },
        note,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::HeadPose;

    fn track(frames: usize) -> Track {
        Track {
            weights: vec![[0.1; N_OUT]; frames],
            head: vec![HeadPose::default(); frames],
        }
    }

    #[test]
    fn silence_is_refused_and_speech_passes() {
        let e = check_not_silent(&vec![0.0; 16000]).unwrap_err().to_string();
        assert!(e.contains("silence"), "{e}");
        let e = check_not_silent(&vec![1e-4; 16000])
            .unwrap_err()
            .to_string();
        assert!(e.contains("silence"), "{e}");
        let tone: Vec<f32> = (0..16000).map(|i| 0.1 * (i as f32 * 0.1).sin()).collect();
        check_not_silent(&tone).unwrap();
    }

    #[test]
    fn short_reference_is_refused() {
        let f = vec![0.0; 2 * 50 * 4];
        let e = align(&f, 4, 2.0, &track(50)).err().unwrap().to_string();
        assert!(e.contains("2.00 s long") && e.contains("at least 3"), "{e}");
    }

    #[test]
    fn mismatch_is_measured_and_small_ones_trimmed() {
        let f = vec![0.0; 2 * 250 * 4];
        // 10 s of audio, 8 s of track: 2 s apart.
        let e = align(&f, 4, 10.0, &track(200)).err().unwrap().to_string();
        assert!(
            e.contains("2.00 s longer") && e.contains("audio is 10.00 s"),
            "{e}"
        );
        let e = align(&f, 4, 8.0, &track(250)).err().unwrap().to_string();
        assert!(e.contains("the track is 2.00 s longer"), "{e}");
        // 10 s of audio, 9.6 s of track: trimmed to the track.
        let (r, note) = align(&f, 4, 10.0, &track(240)).unwrap();
        assert_eq!(r.frames(), 240);
        assert_eq!(r.features.len(), 2 * 240 * 4);
        assert!(note.unwrap().contains("0.40 s"));
    }
}
