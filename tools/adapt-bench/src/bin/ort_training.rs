//! Candidate 3 probe: ort 2.0.0-rc.15 with the project's features (load-dynamic, api-31) plus `training`.
//! Loads an ONNX Runtime library (argument, else ORT_DYLIB_PATH) and asks for the training API, which
//! `ort::training::Trainer` needs. Prints one JSON line: whether the library loads and whether training is there.
//! A real benchmark would also need the training artifacts (training/eval/optimizer ONNX graphs + checkpoint)
//! that only the Python package `onnxruntime-training` generates; see README.md.

fn main() {
    let path = std::env::args()
        .nth(1)
        .or_else(|| std::env::var("ORT_DYLIB_PATH").ok())
        .unwrap_or_default();
    let (loaded, training, error) = match ort::init_from(&path) {
        Err(e) => (false, false, e.to_string()),
        Ok(builder) => match builder.build() {
            Err(e) => (true, false, e.to_string()),
            Ok(_env) => match ort::training::training_api() {
                Ok(_) => (true, true, String::new()),
                Err(e) => (true, false, e.to_string()),
            },
        },
    };
    let error = error.replace('\\', "\\\\").replace('"', "\\\"");
    println!(
        "{{\"candidate\":\"ort-training\",\"kind\":\"probe\",\"library\":\"{path}\",\"loaded\":{loaded},\"training_api\":{training},\"error\":\"{error}\"}}"
    );
}
