#!/usr/bin/env bash
# Stops the virtual microphone's PulseAudio daemon by the pid in its pid file.
D=${VMIC_DIR:?set VMIC_DIR}
P=$(cat "$D/run/pulse/pid" 2>/dev/null) || exit 0
kill "$P" 2>/dev/null || exit 0
for _ in $(seq 50); do kill -0 "$P" 2>/dev/null || exit 0; sleep 0.1; done
kill -9 "$P" 2>/dev/null || true
