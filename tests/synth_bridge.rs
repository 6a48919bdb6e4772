//! Inference through the pyo3 bridge with a tiny model built in code: right size, deterministic by
//! seed, Python errors arrive with their traceback. Needs the project venv (`ROPA_VENV`, exported by
//! `make test`); without it the tests fail, unless `ROPA_SKIP_PYTHON_TESTS=1` asks to skip them.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ropa::synth::{ModelSource, SampleSettings, SynthError, Synthesiser};

use numpy::ndarray::Array4;

fn venv_present() -> bool {
    match std::env::var_os("ROPA_VENV") {
        Some(v) if std::path::Path::new(&v).join("bin/python").exists() => true,
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => {
            eprintln!("ROPA_SKIP_PYTHON_TESTS=1: skipping the bridge test");
            false
        }
        _ => panic!("ROPA_VENV is not set or has no bin/python: run `make test` (or `make venv` and export ROPA_VENV), or set ROPA_SKIP_PYTHON_TESTS=1 to skip"),
    }
}

fn frames(n: usize, seed: u8) -> Array4<u8> {
    Array4::from_shape_fn((n, 16, 16, 3), |(i, y, x, c)| {
        (i as u8)
            .wrapping_mul(31)
            .wrapping_add((y * 16 + x) as u8)
            .wrapping_mul(c as u8 + 1)
            .wrapping_add(seed)
    })
}

#[test]
fn tiny_model_through_the_bridge() -> Result<(), SynthError> {
    if !venv_present() {
        return Ok(());
    }
    let model = serde_json::json!({
        "kind": "controlnet",
        "tiny": {"block_out_channels": [8, 16], "cross_attention_dim": 16, "attention_head_dim": 8}
    });
    let synth = Synthesiser::load(&ModelSource::Config(model), Some("cpu"))?;
    let source = frames(2, 0);
    let skeleton = frames(2, 100);
    let prompts = vec!["lift the ball".to_string(), "open the drawer".to_string()];
    let settings = SampleSettings {
        steps: 3,
        seed: 5,
        batch_size: 2,
        ..SampleSettings::default()
    };
    let a = synth.rgb(source.view(), skeleton.view(), &prompts, &settings)?;
    let b = synth.rgb(source.view(), skeleton.view(), &prompts, &settings)?;
    assert_eq!(a.shape(), &[2, 16, 16, 3]);
    assert_eq!(a, b, "same seed, same images");
    let c = synth.rgb(
        source.view(),
        skeleton.view(),
        &prompts,
        &SampleSettings {
            seed: 6,
            ..settings.clone()
        },
    )?;
    assert_ne!(a, c, "another seed, other images");

    // A Python-side error comes back with its type and traceback.
    let bad = SampleSettings {
        scheduler: "euler".to_string(),
        ..settings
    };
    match synth.rgb(source.view(), skeleton.view(), &prompts, &bad) {
        Err(SynthError::Python {
            kind,
            message,
            traceback,
            ..
        }) => {
            assert_eq!(kind, "ValueError");
            assert!(message.contains("synth.scheduler"), "{message}");
            assert!(traceback.contains("Traceback"), "{traceback}");
        }
        other => {
            return Err(SynthError::Input {
                what: "test".to_string(),
                reason: format!("expected a Python ValueError, got {other:?}"),
            })
        }
    }
    // Shape errors are caught before Python.
    let wrong = frames(1, 0);
    assert!(matches!(
        synth.rgb(
            source.view(),
            wrong.view(),
            &prompts,
            &SampleSettings::default()
        ),
        Err(SynthError::Input { .. })
    ));
    Ok(())
}
