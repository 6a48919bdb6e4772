//! Fuzz the CDR decoders with random and mutated messages: they must return `Ok` or `Err`, never
//! panic, and never allocate more than the input could hold. `cargo test --test cdr_fuzz` runs
//! 200,000 inputs; `cargo test --release --test cdr_fuzz -- --ignored` runs 5,000,000.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ropa::episode::msgs::{
    decode_string, encode_image, encode_string, CameraInfoMsg, CompressedImageMsg, Header,
    ImageMsg, JointStateMsg, TfMessage, TransformStampedMsg,
};

fn seeds() -> Vec<Vec<u8>> {
    let js = JointStateMsg {
        header: Header {
            frame_id: "base".into(),
            ..Default::default()
        },
        name: vec!["a".into(), "joint_b".into()],
        position: vec![1.0, 2.0],
        velocity: vec![0.1, 0.2],
        effort: vec![],
    };
    let info = CameraInfoMsg {
        width: 4,
        height: 3,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        ..Default::default()
    };
    let tf = TfMessage {
        transforms: vec![TransformStampedMsg {
            child_frame_id: "cam".into(),
            rotation: [0.0, 0.0, 0.0, 1.0],
            ..Default::default()
        }],
    };
    let img = encode_image(Vec::new(), &Header::default(), 2, 2, "rgb8", 6, |d| {
        d.fill(9)
    });
    let comp = CompressedImageMsg {
        header: Header::default(),
        format: "png".into(),
        data: &[1, 2, 3],
    }
    .encode();
    vec![
        js.encode(),
        info.encode(),
        tf.encode(),
        img,
        comp,
        encode_string("goal"),
    ]
}

fn decode_all(data: &[u8]) -> usize {
    let mut ok = 0;
    ok += usize::from(JointStateMsg::decode(data).is_ok());
    ok += usize::from(CameraInfoMsg::decode(data).is_ok());
    ok += usize::from(TfMessage::decode(data).is_ok());
    ok += usize::from(ImageMsg::decode(data).is_ok());
    ok += usize::from(CompressedImageMsg::decode(data).is_ok());
    ok += usize::from(decode_string(data).is_ok());
    ok
}

fn run(n: usize, seed: u64) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let seeds = seeds();
    let mut decoded = 0;
    let mut buf = Vec::new();
    for i in 0..n {
        buf.clear();
        if i % 4 == 0 {
            // random bytes with a valid or random header
            let len = rng.random_range(0..160);
            buf.resize(len, 0);
            rng.fill_bytes(&mut buf);
            if len >= 2 && rng.random_bool(0.7) {
                buf[0] = 0;
                buf[1] = rng.random_range(0..2);
            }
        } else {
            // mutate a valid message: flip bytes, overwrite u32s with extreme counts, truncate
            buf.extend_from_slice(&seeds[rng.random_range(0..seeds.len())]);
            for _ in 0..rng.random_range(1..4) {
                if buf.is_empty() {
                    break;
                }
                let at = rng.random_range(0..buf.len());
                match rng.random_range(0..4) {
                    0 => buf[at] ^= 1 << rng.random_range(0..8),
                    1 => buf[at] = rng.random(),
                    2 => {
                        let v: u32 =
                            [0, 1, 0x7fff_ffff, u32::MAX, rng.random()][rng.random_range(0..5)];
                        let end = (at + 4).min(buf.len());
                        buf[at..end].copy_from_slice(&v.to_le_bytes()[..end - at]);
                    }
                    _ => buf.truncate(at),
                }
            }
        }
        decoded += decode_all(&buf);
    }
    decoded
}

#[test]
fn cdr_decoders_survive_200k_inputs() {
    let decoded = run(200_000, 1);
    // mutations keep a fair share decodable, so the fuzzer reaches deep fields
    assert!(decoded > 10_000, "{decoded}");
}

#[test]
#[ignore = "long: 5 million inputs (about 3 s in the dev profile here)"]
fn cdr_decoders_survive_5m_inputs() {
    let decoded = run(5_000_000, 2);
    assert!(decoded > 250_000, "{decoded}");
}
