//! `ropa demo-data`: generated episodes against their own truth (issue 6).

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ropa::demo::{demo_rig, generate_episode, DemoOptions};

#[test]
fn episodes_generate() {
    let rig = demo_rig().unwrap();
    for i in 0..4 {
        let ep = generate_episode(&rig, &DemoOptions::default(), i).unwrap();
        eprintln!("{i}: {:?}", ep.scene.object.shape);
    }
}
