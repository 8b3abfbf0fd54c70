//! VMC protocol sender (OSC over UDP), the way face trackers (Waidayo, iFacialMocap) drive VSeeFace, VNyan,
//! VMagicMirror or EVMC4U: as an "Assistant" sending to the Performer's port (39540 by default) or a
//! Marionette's (39539). Per frame, one OSC bundle:
//!
//! - `/VMC/Ext/OK 1`, `/VMC/Ext/T <seconds>`
//! - `/VMC/Ext/Blend/Val <name> <value>` for the 52 ARKit weights under their "perfect sync" clip names
//!   (UpperCamelCase, e.g. `JawOpen`, case-sensitive as VRM requires), plus the VRM presets `A I U E O Blink
//!   Blink_L Blink_R` derived from them for models without perfect-sync clips, then `/VMC/Ext/Blend/Apply`
//! - `/VMC/Ext/Bone/Pos Head 0 0 0 qx qy qz qw`: the head rotation in Unity's left-handed frame (x right,
//!   y up, z forward; the avatar faces the viewer).
//!
//! UDP is fire-and-forget: nothing listening is not an error (`send_to` on an unconnected socket); send
//! failures are counted and never stop the run. Nothing allocates per frame.

use super::osc::{Arg, Bundle};
use super::FrameSink;
use crate::arkit;
use crate::error::SinkError;
use crate::frame::OutputFrame;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

pub const DEFAULT_PORT: u16 = 39540;

pub struct VmcSink {
    socket: UdpSocket,
    target: SocketAddr,
    bundle: Bundle,
    names: Vec<String>,
    pub sent: u64,
    pub send_errors: u64,
}

fn weight(w: &[f32; arkit::COUNT], name: &str) -> f32 {
    arkit::index_of(name).map_or(0.0, |i| w[i])
}

/// The VRM 0.x presets from ARKit weights (for avatars without perfect-sync clips).
pub fn vrm_presets(w: &[f32; arkit::COUNT]) -> [(&'static str, f32); 8] {
    let jaw = weight(w, "jawOpen");
    let funnel = weight(w, "mouthFunnel");
    let pucker = weight(w, "mouthPucker");
    let stretch = 0.5 * (weight(w, "mouthStretchLeft") + weight(w, "mouthStretchRight"));
    let smile = 0.5 * (weight(w, "mouthSmileLeft") + weight(w, "mouthSmileRight"));
    let (bl, br) = (weight(w, "eyeBlinkLeft"), weight(w, "eyeBlinkRight"));
    let c = |v: f32| v.clamp(0.0, 1.0);
    [
        ("A", c(jaw * (1.0 - pucker) * (1.0 - funnel * 0.5))),
        ("I", c((smile + stretch) * 0.7 * (1.0 - jaw))),
        ("U", c(pucker * (1.0 - jaw * 0.5))),
        ("E", c(stretch * jaw * 1.5)),
        ("O", c(funnel * jaw.max(0.3))),
        ("Blink", c(bl.min(br))),
        ("Blink_L", c(bl)),
        ("Blink_R", c(br)),
    ]
}

/// Head rotation as a Unity quaternion [x, y, z, w]. Our head pose is in the avatar's right-handed glTF frame
/// (x right, y up, z towards the viewer; `HeadPose::to_quat`, YXZ Euler); Unity is left-handed with z pointing
/// the other way, and mirroring z maps a rotation (x, y, z, w) to (-x, -y, z, w). Not checked against a running
/// VSeeFace here (none on these machines): the sign convention may need a flip per application.
pub fn unity_head_quat(pitch: f32, yaw: f32, roll: f32) -> [f32; 4] {
    let q = crate::frame::HeadPose { pitch, yaw, roll }.to_quat();
    [-q.x, -q.y, q.z, q.w]
}

impl VmcSink {
    /// `target`: "host:port" (port default 39540 when only a host is given).
    pub fn connect(target: &str) -> Result<VmcSink, SinkError> {
        let spec = if target.contains(':') {
            target.to_string()
        } else {
            format!("{target}:{DEFAULT_PORT}")
        };
        let err = |e: std::io::Error| SinkError::Io {
            path: format!("vmc://{spec}").into(),
            source: e,
        };
        let target = spec
            .to_socket_addrs()
            .map_err(err)?
            .next()
            .ok_or_else(|| err(std::io::Error::other("the address resolves to nothing")))?;
        let bind: SocketAddr = if target.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(bind).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        let names = (0..arkit::COUNT)
            .map(|i| arkit::livelink_name(i).unwrap_or_default())
            .collect();
        Ok(VmcSink {
            socket,
            target,
            bundle: Bundle::new(),
            names,
            sent: 0,
            send_errors: 0,
        })
    }

    /// The bundle for one frame (also used by tests).
    pub fn encode(&mut self, f: &OutputFrame) -> &[u8] {
        let b = &mut self.bundle;
        b.begin();
        b.add("/VMC/Ext/OK", &[Arg::I(1)]);
        b.add("/VMC/Ext/T", &[Arg::F(f.time as f32)]);
        for (name, &v) in self.names.iter().zip(f.face.weights.iter()) {
            b.add("/VMC/Ext/Blend/Val", &[Arg::S(name), Arg::F(v)]);
        }
        for (name, v) in vrm_presets(&f.face.weights) {
            b.add("/VMC/Ext/Blend/Val", &[Arg::S(name), Arg::F(v)]);
        }
        b.add("/VMC/Ext/Blend/Apply", &[]);
        let h = f.face.head;
        let q = unity_head_quat(h.pitch, h.yaw, h.roll);
        b.add(
            "/VMC/Ext/Bone/Pos",
            &[
                Arg::S("Head"),
                Arg::F(0.0),
                Arg::F(0.0),
                Arg::F(0.0),
                Arg::F(q[0]),
                Arg::F(q[1]),
                Arg::F(q[2]),
                Arg::F(q[3]),
            ],
        );
        &self.bundle.bytes
    }
}

impl FrameSink for VmcSink {
    fn write(&mut self, f: &OutputFrame) -> Result<(), SinkError> {
        self.encode(f);
        match self.socket.send_to(&self.bundle.bytes, self.target) {
            Ok(_) => self.sent += 1,
            Err(_) => self.send_errors += 1,
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        if self.send_errors > 0 {
            log::warn!(
                "VMC sink {}: {} of {} frames could not be sent",
                self.target,
                self.send_errors,
                self.sent + self.send_errors
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{FaceState, HeadPose};

    #[test]
    fn a_frame_arrives_as_one_vmc_bundle() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let mut sink = VmcSink::connect(&rx.local_addr().unwrap().to_string()).unwrap();
        let mut face = FaceState::NEUTRAL;
        face.weights[arkit::index_of("jawOpen").unwrap()] = 0.75;
        face.head = HeadPose {
            pitch: 0.0,
            yaw: 30.0,
            roll: 0.0,
        };
        sink.write(&OutputFrame {
            index: 3,
            time: 0.12,
            face,
            latency: None,
        })
        .unwrap();
        let mut buf = [0u8; 65536];
        let n = rx.recv(&mut buf).unwrap();
        let msgs = super::super::osc::decode_bundle(&buf[..n]).unwrap();
        assert_eq!(msgs.first().unwrap().0, "/VMC/Ext/OK");
        let jaw = msgs
            .iter()
            .find(|(a, v)| a == "/VMC/Ext/Blend/Val" && v[0] == "JawOpen")
            .unwrap();
        assert_eq!(jaw.1[1], "0.75");
        assert!(msgs
            .iter()
            .any(|(a, v)| a == "/VMC/Ext/Blend/Val" && v[0] == "A"));
        let apply = msgs
            .iter()
            .position(|(a, _)| a == "/VMC/Ext/Blend/Apply")
            .unwrap();
        let head = msgs
            .iter()
            .position(|(a, _)| a == "/VMC/Ext/Bone/Pos")
            .unwrap();
        assert!(apply < head);
        // 30 degrees of yaw: |q.y| = sin(15 deg), w = cos(15 deg).
        let q: Vec<f32> = msgs[head].1[4..]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        assert!((q[1].abs() - 15f32.to_radians().sin()).abs() < 1e-5);
        assert!((q[3] - 15f32.to_radians().cos()).abs() < 1e-5);
        assert_eq!(msgs.len(), 2 + 52 + 8 + 2);
    }

    #[test]
    fn nothing_listening_is_not_an_error() {
        let mut sink = VmcSink::connect("127.0.0.1:9").unwrap();
        for i in 0..5 {
            sink.write(&OutputFrame {
                index: i,
                time: 0.0,
                face: FaceState::NEUTRAL,
                latency: None,
            })
            .unwrap();
        }
        assert!(sink.finish().is_ok());
    }
}
