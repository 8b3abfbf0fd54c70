//! Which cpal host (audio API) captures the microphone: ALSA, PulseAudio's native protocol, or chosen
//! automatically (`audio.host`, `--audio-host`).
//!
//! "auto" tries the hosts in [`AUTO_ORDER`] and takes the first that has the device asked for (or, with no
//! device named, a default input): a device only one host knows (an ALSA plugin PCM such as the virtual
//! microphone, a PulseAudio source name) opens on that host. ARCHITECTURE.md ("Audio hosts") gives the
//! measurements behind the order.

use crate::error::AudioError;
use cpal::traits::{DeviceTrait, HostTrait};
use std::fmt;
use std::str::FromStr;

/// The `audio.host` setting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AudioHost {
    /// The first host of [`AUTO_ORDER`] that has the device.
    #[default]
    Auto,
    Alsa,
    #[serde(alias = "pulse")]
    PulseAudio,
}

/// A concrete cpal host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HostKind {
    Alsa,
    PulseAudio,
}

/// The order "auto" tries the hosts in (see the module docs).
pub const AUTO_ORDER: [HostKind; 2] = [HostKind::Alsa, HostKind::PulseAudio];

impl AudioHost {
    /// The hosts to try, in order: one for a named host, [`AUTO_ORDER`] for auto.
    pub fn candidates(self) -> &'static [HostKind] {
        match self {
            AudioHost::Auto => &AUTO_ORDER,
            AudioHost::Alsa => &[HostKind::Alsa],
            AudioHost::PulseAudio => &[HostKind::PulseAudio],
        }
    }

    /// The setting's name as the config and the command line spell it.
    pub fn name(self) -> &'static str {
        match self {
            AudioHost::Auto => "auto",
            AudioHost::Alsa => "alsa",
            AudioHost::PulseAudio => "pulseaudio",
        }
    }
}

impl fmt::Display for AudioHost {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Parses "auto", "alsa", "pulseaudio" (or "pulse"), in any case.
impl FromStr for AudioHost {
    type Err = AudioError;

    fn from_str(s: &str) -> Result<Self, AudioError> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(AudioHost::Auto),
            "alsa" => Ok(AudioHost::Alsa),
            "pulseaudio" | "pulse" => Ok(AudioHost::PulseAudio),
            other => Err(AudioError::Host {
                host: other.to_string(),
                reason: "unknown audio host (auto, alsa, pulseaudio)".into(),
            }),
        }
    }
}

impl HostKind {
    pub fn name(self) -> &'static str {
        match self {
            HostKind::Alsa => "alsa",
            HostKind::PulseAudio => "pulseaudio",
        }
    }

    fn id(self) -> cpal::HostId {
        match self {
            HostKind::Alsa => cpal::HostId::Alsa,
            HostKind::PulseAudio => cpal::HostId::PulseAudio,
        }
    }

    /// Connects to the host (for PulseAudio: to the server; fails when none answers).
    pub fn open(self) -> Result<cpal::Host, AudioError> {
        cpal::host_from_id(self.id()).map_err(|e| AudioError::Host {
            host: self.name().into(),
            reason: e.to_string(),
        })
    }
}

impl fmt::Display for HostKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The input devices of `host`.
pub fn input_devices(host: &cpal::Host, kind: HostKind) -> Result<Vec<cpal::Device>, AudioError> {
    Ok(host
        .input_devices()
        .map_err(|e| AudioError::Host {
            host: kind.name().into(),
            reason: e.to_string(),
        })?
        .collect())
}

/// A device's id as `adamesh devices` prints it.
pub fn id_of(d: &cpal::Device) -> String {
    d.id().map(|i| i.to_string()).unwrap_or_default()
}

/// A device's description as `adamesh devices` prints it.
pub fn description_of(d: &cpal::Device) -> String {
    d.description().map(|x| x.to_string()).unwrap_or_default()
}

/// Which of `names` (id, description) pairs `want` means: an exact id, then an exact description, then a
/// case-insensitive substring of either.
pub fn pick_by_name(names: &[(String, String)], want: &str) -> Option<usize> {
    let lower = want.to_ascii_lowercase();
    names
        .iter()
        .position(|(id, _)| id == want)
        .or_else(|| names.iter().position(|(_, desc)| desc == want))
        .or_else(|| {
            names.iter().position(|(id, desc)| {
                id.to_ascii_lowercase().contains(&lower)
                    || desc.to_ascii_lowercase().contains(&lower)
            })
        })
}

/// Finds `name` (or the default input) on the hosts `choice` allows, in order; returns the device and the host
/// it was found on. The error names what each host said.
pub fn find_device(
    choice: AudioHost,
    name: Option<&str>,
) -> Result<(cpal::Device, HostKind), AudioError> {
    let mut failures = Vec::new();
    let mut available = Vec::new();
    for &kind in choice.candidates() {
        let host = match kind.open() {
            Ok(h) => h,
            Err(e) => {
                failures.push(e.to_string());
                continue;
            }
        };
        match name {
            None => match host.default_input_device() {
                Some(d) => return Ok((d, kind)),
                None => failures.push(format!("{kind}: no default input")),
            },
            Some(want) => {
                let devices = match input_devices(&host, kind) {
                    Ok(d) => d,
                    Err(e) => {
                        failures.push(e.to_string());
                        continue;
                    }
                };
                let names: Vec<(String, String)> = devices
                    .iter()
                    .map(|d| (id_of(d), description_of(d)))
                    .collect();
                if let Some(i) = pick_by_name(&names, want) {
                    if let Some(d) = devices.into_iter().nth(i) {
                        return Ok((d, kind));
                    }
                }
                available.extend(names.into_iter().map(|(id, _)| id));
            }
        }
    }
    match name {
        Some(want) if failures.is_empty() || !available.is_empty() => {
            Err(AudioError::DeviceNotFound {
                name: want.into(),
                available: if available.is_empty() {
                    "none".into()
                } else {
                    available.join(", ")
                },
            })
        }
        Some(want) => Err(AudioError::Device {
            name: want.into(),
            reason: failures.join("; "),
        }),
        None if failures.iter().all(|f| f.ends_with("no default input")) => {
            Err(AudioError::NoDefaultDevice)
        }
        None => Err(AudioError::Host {
            host: choice.name().into(),
            reason: failures.join("; "),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_spelling_and_refuses_others() {
        assert_eq!("auto".parse::<AudioHost>().unwrap(), AudioHost::Auto);
        assert_eq!("ALSA".parse::<AudioHost>().unwrap(), AudioHost::Alsa);
        assert_eq!(
            "pulseaudio".parse::<AudioHost>().unwrap(),
            AudioHost::PulseAudio
        );
        assert_eq!("Pulse".parse::<AudioHost>().unwrap(), AudioHost::PulseAudio);
        let e = "jack".parse::<AudioHost>().unwrap_err().to_string();
        assert!(
            e.contains("jack") && e.contains("auto, alsa, pulseaudio"),
            "{e}"
        );
        for h in [AudioHost::Auto, AudioHost::Alsa, AudioHost::PulseAudio] {
            assert_eq!(h.name().parse::<AudioHost>().unwrap(), h);
            assert_eq!(h.to_string(), h.name());
        }
    }

    #[test]
    fn config_spelling_round_trips() {
        #[derive(serde::Deserialize, serde::Serialize)]
        struct T {
            host: AudioHost,
        }
        for (text, want) in [
            ("auto", AudioHost::Auto),
            ("alsa", AudioHost::Alsa),
            ("pulseaudio", AudioHost::PulseAudio),
            ("pulse", AudioHost::PulseAudio),
        ] {
            let t: T = toml::from_str(&format!("host = \"{text}\"")).unwrap();
            assert_eq!(t.host, want);
        }
        let out = toml::to_string(&T {
            host: AudioHost::PulseAudio,
        })
        .unwrap();
        assert_eq!(out.trim(), "host = \"pulseaudio\"");
        assert!(toml::from_str::<T>("host = \"oss\"").is_err());
    }

    #[test]
    fn candidates_follow_the_choice() {
        assert_eq!(AudioHost::Auto.candidates(), &AUTO_ORDER);
        assert_eq!(AudioHost::Alsa.candidates(), &[HostKind::Alsa]);
        assert_eq!(AudioHost::PulseAudio.candidates(), &[HostKind::PulseAudio]);
        // Both hosts are tried by auto, each once.
        assert!(AUTO_ORDER.contains(&HostKind::Alsa) && AUTO_ORDER.contains(&HostKind::PulseAudio));
        assert_ne!(AUTO_ORDER[0], AUTO_ORDER[1]);
    }

    #[test]
    fn names_match_exact_id_then_description_then_substring() {
        let names = vec![
            ("pulse".to_string(), "PulseAudio Sound Server".to_string()),
            ("wavmic".to_string(), "WAV-file virtual mic".to_string()),
            (
                "vmic.monitor".to_string(),
                "Monitor of VirtualMic".to_string(),
            ),
        ];
        assert_eq!(pick_by_name(&names, "wavmic"), Some(1));
        assert_eq!(pick_by_name(&names, "Monitor of VirtualMic"), Some(2));
        // "vmic" is a substring of "wavmic" (first) and of "vmic.monitor": the first listed wins.
        assert_eq!(pick_by_name(&names, "vmic"), Some(1));
        assert_eq!(pick_by_name(&names, "MONITOR"), Some(2));
        assert_eq!(pick_by_name(&names, "pulse"), Some(0));
        assert_eq!(pick_by_name(&names, "hw:3"), None);
    }
}
