# The models/manifest.toml entries (role=file or file), sourced by make-bundle.sh and pose-side-by-side.sh.
# shellcheck disable=SC2034
BUNDLE_FILES=(speech_encoder.onnx speech_encoder.frontend.onnx speech_encoder.context.onnx speech_encoder.stream.onnx
              expression.onnx expression.step.onnx
              pose_gpt_step.onnx pose_vq_encoder.onnx pose_vq_decoder.onnx pose_styles=pose_styles.amdb
              speech_clusters=speech_encoder.kmeans512.npy)
