#!/usr/bin/env bash
# Starts the virtual microphone: VMIC_DIR (scratch folder) and VMIC_RAW (s16le 16 kHz mono file) must be set.
# Prints the environment a client needs. Stop with stop.sh (by pid, never by name). VMIC_KEEP_AWAKE=0 leaves the
# null sink idle at its 2 s blocks (the first capture callback then comes up to 2 s late; see vmic.pa.in).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
D=${VMIC_DIR:?set VMIC_DIR}
RAW=${VMIC_RAW:?set VMIC_RAW}
mkdir -p "$D/run" "$D/home"
chmod 700 "$D/run"
if [ "${VMIC_KEEP_AWAKE:-1}" = 0 ]; then
  sed -e "s#@DIR@#$D#g" -e '/# keep-awake$/d' "$here/vmic.pa.in" > "$D/vmic.pa"
else
  sed -e "s#@DIR@#$D#g" -e 's/ # keep-awake$//' "$here/vmic.pa.in" > "$D/vmic.pa"
fi
sed "s#@RAW@#$RAW#g" "$here/vmic-alsa.conf.in" > "$D/vmic.conf"
HOME=$D/home XDG_RUNTIME_DIR=$D/run pulseaudio --daemonize=yes --exit-idle-time=-1 --disallow-exit -n \
  -F "$D/vmic.pa" --log-target=file:"$D/pa.log" --use-pid-file=yes
for _ in $(seq 100); do [ -S "$D/run/native" ] && break; sleep 0.05; done
[ -S "$D/run/native" ] || { echo "vmic: PulseAudio did not start; see $D/pa.log" >&2; exit 1; }
echo "PULSE_SERVER=unix:$D/run/native"
echo "ALSA_CONFIG_PATH=/usr/share/alsa/alsa.conf:$D/vmic.conf"
