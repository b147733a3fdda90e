//! The bad-input table (`docs/bad-inputs.md`): each kind of bad input a user can hand the
//! library, and the error they see. The test produces every error and checks that the
//! table quotes it, so the document cannot drift from the code.

use std::collections::HashMap;

use embodied_diffusion::gpu::{GpuContext, GpuOptions};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::{
    BackendChoice, Engine, EngineOptions, Frame, InferOptions, PixelFormat, RobotState,
};

type Tensors = Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>;

/// The tiny random weights file, edited.
fn edited(f: impl FnOnce(&mut Tensors, &mut HashMap<String, String>)) -> Vec<u8> {
    let bytes = Network::random_file(Preset::Tiny, 3).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Tensors = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    f(&mut tensors, &mut meta);
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

fn load_error(bytes: &[u8]) -> String {
    match Network::from_bytes(bytes, "weights.safetensors") {
        Ok(_) => "LOADED WITHOUT AN ERROR".into(),
        Err(e) => e.to_string(),
    }
}

fn infer_error(o: &InferOptions, frame: &Frame<'_>, state: &RobotState<'_>) -> String {
    let mut e = Engine::random(
        Preset::Tiny,
        1,
        &EngineOptions {
            backend: BackendChoice::Cpu,
            ..Default::default()
        },
    )
    .unwrap();
    e.infer(frame, state, o)
        .map(|_| ())
        .unwrap_err()
        .to_string()
}

#[test]
fn every_bad_input_in_the_table_gives_the_documented_error() {
    let good = Network::random_file(Preset::Tiny, 3).unwrap();
    let rgb = vec![100u8; 16 * 16 * 3];
    let frame = Frame::rgb8(16, 16, &rgb);
    let state = RobotState {
        pose: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
        embodiment: "ugv",
    };
    let o = InferOptions {
        candidates: 1,
        steps: 1,
        ..Default::default()
    };
    let rows: Vec<(&str, String)> = vec![
        (
            "truncated weights file",
            load_error(&good[..good.len() / 2]),
        ),
        (
            "not a safetensors file",
            load_error(b"GIF89a this is not a weights file"),
        ),
        (
            "safetensors without the engine's config",
            load_error(&edited(|_, m| {
                m.clear();
            })),
        ),
        (
            "wrong tensor shape",
            load_error(&edited(|t, _| {
                let e = t.iter_mut().find(|e| e.0 == "unet.conv_in.weight").unwrap();
                e.2[0] += 1;
                e.3.extend(vec![0u8; e.3.len() / (e.2[0] - 1)]);
            })),
        ),
        (
            "missing tensor",
            load_error(&edited(|t, _| t.retain(|e| e.0 != "unet.conv_out.bias"))),
        ),
        (
            "unexpected extra tensor",
            load_error(&edited(|t, _| {
                t.push((
                    "unet.extra.weight".into(),
                    safetensors::Dtype::F32,
                    vec![1],
                    vec![0; 4],
                ))
            })),
        ),
        (
            "unsupported dtype",
            load_error(&edited(|t, _| {
                let e = t.iter_mut().find(|e| e.0 == "unet.conv_out.bias").unwrap();
                e.1 = safetensors::Dtype::I32;
            })),
        ),
        (
            "unsupported config option",
            load_error(&edited(|_, m| {
                let c = m.get_mut("embodied_diffusion").unwrap();
                assert!(c.contains("\"hidden_act\":\"gelu\""));
                *c = c.replace("\"hidden_act\":\"gelu\"", "\"hidden_act\":\"relu\"");
            })),
        ),
        (
            "NaN or infinite weights",
            load_error(&edited(|t, _| {
                let e = t.iter_mut().find(|e| e.0 == "unet.conv_out.bias").unwrap();
                e.3[..4].copy_from_slice(&f32::NAN.to_le_bytes());
            })),
        ),
        (
            "NaN pose",
            infer_error(
                &o,
                &frame,
                &RobotState {
                    pose: [0.0, f32::NAN, 0.3, 0.0, 0.0, 0.0],
                    embodiment: "ugv",
                },
            ),
        ),
        (
            "unknown embodiment",
            infer_error(
                &o,
                &frame,
                &RobotState {
                    pose: state.pose,
                    embodiment: "boat",
                },
            ),
        ),
        (
            "empty frame",
            infer_error(&o, &Frame::rgb8(0, 0, &[]), &state),
        ),
        (
            "frame bytes do not match its size",
            infer_error(&o, &Frame::rgb8(16, 15, &rgb), &state),
        ),
        (
            "row stride shorter than a row",
            infer_error(
                &o,
                &Frame::new(16, 16, PixelFormat::Bgra8, 60, &rgb),
                &state,
            ),
        ),
        (
            "unknown pixel format",
            PixelFormat::parse("yuv422").unwrap_err().to_string(),
        ),
        (
            "zero candidates",
            infer_error(
                &InferOptions {
                    candidates: 0,
                    ..o.clone()
                },
                &frame,
                &state,
            ),
        ),
        (
            "zero steps",
            infer_error(
                &InferOptions {
                    steps: 0,
                    ..o.clone()
                },
                &frame,
                &state,
            ),
        ),
        (
            "goal outside the map",
            infer_error(
                &InferOptions {
                    goal: Some([64.5, 3.0]),
                    ..o.clone()
                },
                &frame,
                &state,
            ),
        ),
        (
            "GPU adapter missing",
            GpuContext::new(&GpuOptions {
                adapter_name: Some("no-such-gpu".into()),
                ..Default::default()
            })
            .map(|_| ())
            .unwrap_err()
            .to_string(),
        ),
    ];
    let doc = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/bad-inputs.md"
    ))
    .unwrap();
    let mut missing = Vec::new();
    for (what, message) in &rows {
        eprintln!("| {what} | {message} |");
        // The table quotes each message up to its first detail that varies by input.
        let stable: String = message
            .chars()
            .take_while(|c| *c != '(' && *c != ':')
            .collect();
        let stable = stable.trim();
        assert!(
            stable.len() >= 12,
            "{what}: message too short to document: {message}"
        );
        if !doc.contains(what) || !doc.contains(stable) {
            missing.push(format!("{what}: {message}"));
        }
    }
    assert!(
        missing.is_empty(),
        "docs/bad-inputs.md does not quote:\n{}",
        missing.join("\n")
    );
}
