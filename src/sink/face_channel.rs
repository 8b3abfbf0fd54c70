//! A sink that forwards the played-out face to a display (the viewer window) over a small bounded channel.
//! The display only ever wants the newest face: when the channel is full the frame is skipped, never waited for.

use super::FrameSink;
use crate::error::SinkError;
use crate::frame::{FaceState, OutputFrame};
use crossbeam_channel::{Receiver, Sender};

pub struct FaceChannelSink {
    tx: Sender<FaceState>,
}

/// A sink and the receiving end for the display (capacity 8 frames).
pub fn face_channel() -> (FaceChannelSink, Receiver<FaceState>) {
    let (tx, rx) = crossbeam_channel::bounded(8);
    (FaceChannelSink { tx }, rx)
}

impl FrameSink for FaceChannelSink {
    fn write(&mut self, frame: &OutputFrame) -> Result<(), SinkError> {
        // Full or closed (window gone): the display misses a frame; nothing else depends on it.
        let _ = self.tx.try_send(frame.face);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_blocks_when_full() {
        let (mut s, rx) = face_channel();
        let f = OutputFrame {
            index: 0,
            time: 0.0,
            face: FaceState::NEUTRAL,
            latency: None,
        };
        for _ in 0..100 {
            s.write(&f).unwrap();
        }
        assert_eq!(rx.len(), 8);
        drop(rx);
        s.write(&f).unwrap();
    }
}
