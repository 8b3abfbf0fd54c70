//! VMC protocol sender (OSC over UDP), the way face trackers (Waidayo, iFacialMocap) drive VSeeFace, VNyan,
//! VMagicMirror or EVMC4U: as an "Assistant" sending to the Performer's port (39540 by default) or a
//! Marionette's (39539). Per frame, in this order (VMC protocol, <https://protocol.vmc.info>):
//!
//! - `/VMC/Ext/OK 1`, `/VMC/Ext/T <seconds>`
//! - `/VMC/Ext/Bone/Pos Neck ...` (only with a neck share, [`VmcOptions::neck_share`]) and
//!   `/VMC/Ext/Bone/Pos Head px py pz qx qy qz qw`: the bone's local position (its rest position, never the
//!   origin, which makes receivers that apply bone positions, such as EVMC4U, collapse the head onto the neck)
//!   and local rotation, in Unity's frame ([`to_unity_rotation`])
//! - `/VMC/Ext/Blend/Val <name> <value>` per [`BlendshapeNames`], then `/VMC/Ext/Blend/Apply` last
//!
//! The messages are split over as many OSC bundles as it takes to keep every datagram at most
//! [`MAX_DATAGRAM`] bytes (under a 1500-byte Ethernet MTU less IP/UDP headers, so no datagram is fragmented and
//! one lost packet loses part of a frame, not all of it). UDP is fire-and-forget: nothing listening is not an
//! error (`send_to` on an unconnected socket); send failures are counted and never stop the run. Nothing
//! allocates per frame.

use super::osc::{Arg, SplitBundles};
use super::FrameSink;
use crate::arkit;
use crate::error::SinkError;
use crate::frame::OutputFrame;
use glam::Quat;
use std::net::{SocketAddr, UdpSocket};

pub const DEFAULT_PORT: u16 = 39540;

/// The largest datagram sent, in bytes.
pub const MAX_DATAGRAM: usize = 1400;

/// The Head bone's default local position (metres, Unity frame, relative to the Neck): about the neck length
/// of a VRoid Studio or typical adult VRM model. Set the model's own value (Unity: the Head bone's
/// `localPosition` on the normalized humanoid) with `--vmc-head-pos`.
pub const DEFAULT_HEAD_POSITION: [f32; 3] = [0.0, 0.1, 0.0];

/// The Neck bone's default local position (metres, relative to its parent, the UpperChest or Chest); sent
/// only with a neck share.
pub const DEFAULT_NECK_POSITION: [f32; 3] = [0.0, 0.1, 0.0];

/// Which expression names the `/VMC/Ext/Blend/Val` messages carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlendshapeNames {
    /// The 52 ARKit weights under their "perfect sync" clip names (UpperCamelCase, `JawOpen`; case-sensitive
    /// as VRM requires), for models with perfect-sync clips.
    #[default]
    Arkit,
    /// The VRM 0.x presets `A I U E O Blink Blink_L Blink_R`, derived from the ARKit weights
    /// ([`vrm_preset_weights`]), for VRM 0.x models without perfect sync.
    Vrm0,
    /// The VRM 1.0 presets `aa ih ou ee oh blink blinkLeft blinkRight`, the same weights.
    Vrm1,
    /// ARKit and VRM 0.x names together (a model that has both moves its mouth twice).
    Both,
}

impl std::str::FromStr for BlendshapeNames {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "arkit" => Ok(Self::Arkit),
            "vrm0" => Ok(Self::Vrm0),
            "vrm1" => Ok(Self::Vrm1),
            "both" => Ok(Self::Both),
            _ => Err(format!("expected arkit, vrm0, vrm1 or both, not {s:?}")),
        }
    }
}

/// The VRM 0.x preset names, in the order of [`vrm_preset_weights`].
pub const VRM0_NAMES: [&str; 8] = ["A", "I", "U", "E", "O", "Blink", "Blink_L", "Blink_R"];
/// The VRM 1.0 preset expression names, in the order of [`vrm_preset_weights`].
pub const VRM1_NAMES: [&str; 8] = [
    "aa",
    "ih",
    "ou",
    "ee",
    "oh",
    "blink",
    "blinkLeft",
    "blinkRight",
];

/// What the sender sends besides the face weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VmcOptions {
    pub blendshapes: BlendshapeNames,
    /// The Head bone's local position; `None` sends the bone with its rotation only (`Head qx qy qz qw`), for
    /// receivers that take rotations alone (EVMC4U and VSeeFace read eight values and ignore such a message).
    pub head_position: Option<[f32; 3]>,
    /// The Neck bone's local position (used with a neck share; `None` as for the head).
    pub neck_position: Option<[f32; 3]>,
    /// Share of the head rotation carried by the Neck bone, in [0, 1]: the Neck turns by this fraction of the
    /// rotation (slerp from rest) and the Head by the rest, so that together they turn the head as far as
    /// the Head alone would. 0 (default): no Neck message.
    pub neck_share: f32,
}

impl Default for VmcOptions {
    fn default() -> Self {
        VmcOptions {
            blendshapes: BlendshapeNames::Arkit,
            head_position: Some(DEFAULT_HEAD_POSITION),
            neck_position: Some(DEFAULT_NECK_POSITION),
            neck_share: 0.0,
        }
    }
}

/// Parses a bone position option: `X,Y,Z` (metres, finite) or `none`.
pub fn parse_position(s: &str) -> Result<Option<[f32; 3]>, String> {
    if s.trim().eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let v: Vec<f32> = s
        .split(',')
        .map(|c| c.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected X,Y,Z in metres (e.g. 0,0.1,0) or none, not {s:?}"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite() && c.abs() <= 10.0) => Ok(Some([*x, *y, *z])),
        _ => Err(format!(
            "expected three numbers X,Y,Z within ±10 m (e.g. 0,0.1,0) or none, not {s:?}"
        )),
    }
}

pub struct VmcSink {
    socket: UdpSocket,
    target: SocketAddr,
    options: VmcOptions,
    bundles: SplitBundles,
    arkit_names: Vec<String>,
    /// Frames all of whose datagrams were sent.
    pub sent: u64,
    /// Frames with at least one datagram that could not be sent.
    pub send_errors: u64,
}

fn weight(w: &[f32; arkit::COUNT], name: &str) -> f32 {
    arkit::index_of(name).map_or(0.0, |i| w[i])
}

/// The VRM presets (A/aa, I/ih, U/ou, E/ee, O/oh, Blink, Blink_L, Blink_R) from ARKit weights, for avatars
/// without perfect-sync clips; names in [`VRM0_NAMES`] / [`VRM1_NAMES`].
pub fn vrm_preset_weights(w: &[f32; arkit::COUNT]) -> [f32; 8] {
    let jaw = weight(w, "jawOpen");
    let funnel = weight(w, "mouthFunnel");
    let pucker = weight(w, "mouthPucker");
    let stretch = 0.5 * (weight(w, "mouthStretchLeft") + weight(w, "mouthStretchRight"));
    let smile = 0.5 * (weight(w, "mouthSmileLeft") + weight(w, "mouthSmileRight"));
    let (bl, br) = (weight(w, "eyeBlinkLeft"), weight(w, "eyeBlinkRight"));
    let c = |v: f32| v.clamp(0.0, 1.0);
    [
        c(jaw * (1.0 - pucker) * (1.0 - funnel * 0.5)),
        c((smile + stretch) * 0.7 * (1.0 - jaw)),
        c(pucker * (1.0 - jaw * 0.5)),
        c(stretch * jaw * 1.5),
        c(funnel * jaw.max(0.3)),
        c(bl.min(br)),
        c(bl),
        c(br),
    ]
}

/// A rotation in our avatar's frame as the Unity local rotation that turns a VRM humanoid's bone the same way.
///
/// Our avatar (the viewer, `HeadPose::to_quat`) is right-handed, +y up, +z out of the face, +x the character's
/// left: the glTF 2.0 axes in which a VRM 1.0 model faces +z. Unity is left-handed, +y up, and a humanoid
/// there faces +z with +x the character's right; VMC sends Unity local bone rotations (VMC protocol spec,
/// `/VMC/Ext/Bone/Pos`). So the map is a mirror of x, which is how UniVRM imports VRM 1.0 files: UniGLTF
/// `Axes.X` / `ReverseX` (vrm-c/UniVRM, Assets/UniGLTF/Runtime/UniGLTF/IO/Axes.cs): a vector
/// (x, y, z) -> (-x, y, z), a rotation `AngleAxis(-angle, ReverseX(axis))`, i.e. quaternion
/// (x, y, z, w) -> (x, -y, -z, w) (a mirror keeps the axis as a mirrored vector and reverses the sense).
///
/// UniVRM 0.x instead mirrors z (`ReverseZ`, vrm.dev "UniVRM Coordinate Transformations"), because VRM 0.x
/// models face -z in glTF. Applied to our +z-facing frame, a z mirror is the x mirror followed by a half
/// turn about y: yaw is kept, pitch and roll come out inverted (what this sender did before).
pub fn to_unity_rotation(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

/// A vector in our avatar's frame in Unity's (the same x mirror as [`to_unity_rotation`]).
pub fn to_unity_vector(v: glam::Vec3) -> glam::Vec3 {
    glam::Vec3::new(-v.x, v.y, v.z)
}

/// The head rotation (degrees, as in `HeadPose`) as a Unity quaternion [x, y, z, w].
pub fn unity_head_quat(pitch: f32, yaw: f32, roll: f32) -> [f32; 4] {
    let q = to_unity_rotation(crate::frame::HeadPose { pitch, yaw, roll }.to_quat());
    [q.x, q.y, q.z, q.w]
}

/// Splits a Unity head rotation into Neck and Head local rotations: the Neck turns by `share` of it, the Head
/// (a child of the Neck) by the rest, so that `neck * head == q`.
pub fn split_neck(q: Quat, share: f32) -> (Quat, Quat) {
    let neck = Quat::IDENTITY.slerp(q, share.clamp(0.0, 1.0));
    (neck, (neck.inverse() * q).normalize())
}

fn bone(b: &mut SplitBundles, name: &str, pos: Option<[f32; 3]>, q: Quat) {
    let r = [Arg::F(q.x), Arg::F(q.y), Arg::F(q.z), Arg::F(q.w)];
    match pos {
        Some([x, y, z]) => b.add(
            "/VMC/Ext/Bone/Pos",
            &[
                Arg::S(name),
                Arg::F(x),
                Arg::F(y),
                Arg::F(z),
                r[0],
                r[1],
                r[2],
                r[3],
            ],
        ),
        None => b.add("/VMC/Ext/Bone/Pos", &[Arg::S(name), r[0], r[1], r[2], r[3]]),
    }
}

impl VmcSink {
    /// `target`: "host:port" (port default 39540 when only a host is given).
    pub fn connect(target: &str, options: VmcOptions) -> Result<VmcSink, SinkError> {
        let (socket, target) = super::udp_to(target, DEFAULT_PORT, "vmc")?;
        let arkit_names = (0..arkit::COUNT)
            .map(|i| arkit::livelink_name(i).unwrap_or_default())
            .collect();
        Ok(VmcSink {
            socket,
            target,
            options,
            bundles: SplitBundles::new(MAX_DATAGRAM),
            arkit_names,
            sent: 0,
            send_errors: 0,
        })
    }

    /// The datagrams for one frame (also used by tests).
    pub fn encode(&mut self, f: &OutputFrame) -> impl Iterator<Item = &[u8]> + '_ {
        self.fill(f);
        self.bundles.datagrams()
    }

    fn fill(&mut self, f: &OutputFrame) {
        let o = self.options;
        let b = &mut self.bundles;
        b.begin();
        b.add("/VMC/Ext/OK", &[Arg::I(1)]);
        b.add("/VMC/Ext/T", &[Arg::F(f.time as f32)]);
        let q = to_unity_rotation(f.face.head.to_quat());
        if o.neck_share > 0.0 {
            let (neck, head) = split_neck(q, o.neck_share);
            bone(b, "Neck", o.neck_position, neck);
            bone(b, "Head", o.head_position, head);
        } else {
            bone(b, "Head", o.head_position, q);
        }
        if matches!(
            o.blendshapes,
            BlendshapeNames::Arkit | BlendshapeNames::Both
        ) {
            for (name, &v) in self.arkit_names.iter().zip(f.face.weights.iter()) {
                b.add("/VMC/Ext/Blend/Val", &[Arg::S(name), Arg::F(v)]);
            }
        }
        let presets = match o.blendshapes {
            BlendshapeNames::Arkit => None,
            BlendshapeNames::Vrm0 | BlendshapeNames::Both => Some(&VRM0_NAMES),
            BlendshapeNames::Vrm1 => Some(&VRM1_NAMES),
        };
        if let Some(names) = presets {
            for (name, v) in names.iter().zip(vrm_preset_weights(&f.face.weights)) {
                b.add("/VMC/Ext/Blend/Val", &[Arg::S(name), Arg::F(v)]);
            }
        }
        b.add("/VMC/Ext/Blend/Apply", &[]);
        b.finish();
    }
}

impl FrameSink for VmcSink {
    fn write(&mut self, f: &OutputFrame) -> Result<(), SinkError> {
        self.fill(f);
        let mut ok = true;
        for d in self.bundles.datagrams() {
            ok &= self.socket.send_to(d, self.target).is_ok();
        }
        if ok {
            self.sent += 1;
        } else {
            self.send_errors += 1;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        if self.send_errors > 0 {
            log::warn!(
                "VMC sink {}: {} of {} frames could not be sent in full",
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
    use glam::Vec3;

    fn frame(head: HeadPose) -> OutputFrame {
        let mut face = FaceState::NEUTRAL;
        face.weights[arkit::index_of("jawOpen").unwrap()] = 0.75;
        face.head = head;
        OutputFrame {
            index: 3,
            time: 0.12,
            face,
            latency: None,
        }
    }

    fn messages(sink: &mut VmcSink, f: &OutputFrame) -> (Vec<usize>, Vec<(String, Vec<String>)>) {
        let mut sizes = Vec::new();
        let mut all = Vec::new();
        for d in sink.encode(f) {
            sizes.push(d.len());
            all.extend(super::super::osc::decode_bundle(d).unwrap());
        }
        (sizes, all)
    }

    fn pose(pitch: f32, yaw: f32, roll: f32) -> HeadPose {
        HeadPose { pitch, yaw, roll }
    }

    /// The rotation turns our avatar's head and, mapped to Unity, a VRM head the same way in the world: every
    /// direction of the head (forward, up, the character's left) lands on the mapped direction.
    fn turns_alike(h: HeadPose) -> Quat {
        let ours = h.to_quat();
        let unity = to_unity_rotation(ours);
        for v in [Vec3::Z, Vec3::Y, Vec3::X] {
            let a = to_unity_vector(ours * v);
            let b = unity * to_unity_vector(v);
            assert!((a - b).length() < 1e-5, "{h:?} {v}: {a} vs {b}");
        }
        unity
    }

    #[test]
    fn a_pure_yaw_turns_the_unity_head_towards_the_same_side() {
        // +yaw turns our face towards +x, the character's left; in Unity the character's left is -X.
        assert!((pose(0.0, 30.0, 0.0).to_quat() * Vec3::Z).x > 0.4);
        let q = turns_alike(pose(0.0, 30.0, 0.0));
        assert!((q * Vec3::Z).x < -0.4);
        let want = Quat::from_axis_angle(Vec3::Y, -30f32.to_radians());
        assert!(q.abs_diff_eq(want, 1e-6), "{q}");
    }

    #[test]
    fn a_pure_pitch_tips_the_unity_head_the_same_way() {
        // +pitch turns our face down (forward goes to -y), and the Unity face down too: a positive rotation
        // about Unity's +X, as Quaternion.Euler(20, 0, 0) is.
        assert!((pose(20.0, 0.0, 0.0).to_quat() * Vec3::Z).y < -0.3);
        let q = turns_alike(pose(20.0, 0.0, 0.0));
        assert!((q * Vec3::Z).y < -0.3);
        let want = Quat::from_axis_angle(Vec3::X, 20f32.to_radians());
        assert!(q.abs_diff_eq(want, 1e-6), "{q}");
    }

    #[test]
    fn a_pure_roll_tilts_the_unity_head_to_the_same_shoulder() {
        // +roll moves the top of our head towards -x (the character's right); in Unity that is +X.
        assert!((pose(0.0, 0.0, 15.0).to_quat() * Vec3::Y).x < -0.2);
        let q = turns_alike(pose(0.0, 0.0, 15.0));
        assert!((q * Vec3::Y).x > 0.2);
        let want = Quat::from_axis_angle(Vec3::Z, -15f32.to_radians());
        assert!(q.abs_diff_eq(want, 1e-6), "{q}");
    }

    #[test]
    fn combined_rotations_turn_alike() {
        for (p, y, r) in [(10.0, -25.0, 5.0), (-15.0, 40.0, -12.0), (30.0, 60.0, 20.0)] {
            turns_alike(pose(p, y, r));
        }
    }

    #[test]
    fn a_frame_arrives_in_small_bundles_apply_last() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let mut sink =
            VmcSink::connect(&rx.local_addr().unwrap().to_string(), VmcOptions::default()).unwrap();
        let f = frame(pose(0.0, 30.0, 0.0));
        let (sizes, want) = messages(&mut sink, &f);
        sink.write(&f).unwrap();
        let mut buf = [0u8; 65536];
        let mut got = Vec::new();
        for &size in &sizes {
            let n = rx.recv(&mut buf).unwrap();
            assert_eq!(n, size);
            assert!(n <= MAX_DATAGRAM, "{n}");
            got.extend(super::super::osc::decode_bundle(&buf[..n]).unwrap());
        }
        assert!(sizes.len() >= 2);
        assert_eq!(got, want);
        assert_eq!(got.first().unwrap().0, "/VMC/Ext/OK");
        assert_eq!(got.last().unwrap().0, "/VMC/Ext/Blend/Apply");
        let jaw = got
            .iter()
            .find(|(a, v)| a == "/VMC/Ext/Blend/Val" && v[0] == "JawOpen")
            .unwrap();
        assert_eq!(jaw.1[1], "0.75");
        // arkit by default: no VRM presets beside the perfect-sync names.
        assert!(!got.iter().any(|(_, v)| v.first().is_some_and(|n| n == "A")));
        let head = got
            .iter()
            .find(|(a, v)| a == "/VMC/Ext/Bone/Pos" && v[0] == "Head")
            .unwrap();
        let p: Vec<f32> = head.1[1..].iter().map(|s| s.parse().unwrap()).collect();
        assert_eq!(&p[..3], &DEFAULT_HEAD_POSITION);
        assert!((p[4] + 15f32.to_radians().sin()).abs() < 1e-6);
        assert!((p[6] - 15f32.to_radians().cos()).abs() < 1e-6);
        assert_eq!(got.len(), 2 + 1 + 52 + 1);
    }

    #[test]
    fn blendshape_names_follow_the_option() {
        let names = |b: BlendshapeNames| {
            let mut sink = VmcSink::connect(
                "127.0.0.1:9",
                VmcOptions {
                    blendshapes: b,
                    ..VmcOptions::default()
                },
            )
            .unwrap();
            let (_, m) = messages(&mut sink, &frame(HeadPose::default()));
            m.into_iter()
                .filter(|(a, _)| a == "/VMC/Ext/Blend/Val")
                .map(|(_, v)| v[0].clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(names(BlendshapeNames::Arkit).len(), 52);
        assert_eq!(names(BlendshapeNames::Vrm0), VRM0_NAMES);
        assert_eq!(names(BlendshapeNames::Vrm1), VRM1_NAMES);
        let both = names(BlendshapeNames::Both);
        assert_eq!(both.len(), 60);
        assert!(both.contains(&"JawOpen".to_string()) && both.contains(&"A".to_string()));
        assert_eq!("VRM1".parse::<BlendshapeNames>(), Ok(BlendshapeNames::Vrm1));
        assert!("vrm2".parse::<BlendshapeNames>().is_err());
    }

    #[test]
    fn a_neck_share_splits_the_rotation() {
        let q = to_unity_rotation(pose(10.0, 40.0, -5.0).to_quat());
        let (neck, head) = split_neck(q, 0.3);
        assert!((neck * head).abs_diff_eq(q, 1e-5));
        let (_, angle) = neck.to_axis_angle();
        assert!((angle - 0.3 * q.to_axis_angle().1).abs() < 1e-4);
        let mut sink = VmcSink::connect(
            "127.0.0.1:9",
            VmcOptions {
                neck_share: 0.3,
                head_position: None,
                ..VmcOptions::default()
            },
        )
        .unwrap();
        let (_, m) = messages(&mut sink, &frame(pose(10.0, 40.0, -5.0)));
        let bones: Vec<_> = m.iter().filter(|(a, _)| a == "/VMC/Ext/Bone/Pos").collect();
        assert_eq!(bones.len(), 2);
        assert_eq!(bones[0].1[0], "Neck");
        assert_eq!(bones[0].1.len(), 8);
        assert_eq!(bones[1].1[0], "Head");
        // No position: the name and the quaternion only.
        assert_eq!(bones[1].1.len(), 5);
    }

    #[test]
    fn positions_parse() {
        assert_eq!(
            parse_position("0, 0.08,-0.01"),
            Ok(Some([0.0, 0.08, -0.01]))
        );
        assert_eq!(parse_position("None"), Ok(None));
        for bad in ["", "1,2", "1,2,3,4", "a,b,c", "0,nan,0", "0,100,0"] {
            assert!(parse_position(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn nothing_listening_is_not_an_error() {
        let mut sink = VmcSink::connect("127.0.0.1:9", VmcOptions::default()).unwrap();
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
