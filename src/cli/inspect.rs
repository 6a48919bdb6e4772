//! `ropa inspect FILE.mcap [--json]`: topics, counts, duration, cameras, joint names and the goal of
//! an MCAP file; on a damaged file, what is wrong, where and how much is readable (exit 1).

use std::path::PathBuf;

use anyhow::Context;

use crate::episode::{inspect_file, Inspection};

/// Flags of `ropa inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The MCAP file.
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The file is damaged; the report was printed.
#[derive(Debug, thiserror::Error)]
#[error("{file}: damaged at byte {offset} ({record} record): {problem}; {messages} messages in {chunks} chunks readable before it")]
pub struct Damaged {
    file: String,
    offset: u64,
    record: String,
    problem: String,
    messages: u64,
    chunks: u64,
}

/// Run `ropa inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let report =
        inspect_file(&args.file).with_context(|| format!("inspecting {}", args.file.display()))?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).context("serialising the report")?
        );
    } else {
        print!("{}", text(&report));
    }
    match &report.damage {
        Some(d) => Err(Damaged {
            file: args.file.display().to_string(),
            offset: d.offset,
            record: d.record.clone(),
            problem: d.problem.clone(),
            messages: report.messages,
            chunks: report.chunks,
        }
        .into()),
        None => Ok(()),
    }
}

fn text(r: &Inspection) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "file:     {} ({} bytes)", r.path.display(), r.bytes);
    let _ = writeln!(s, "profile:  {:?}, library {:?}", r.profile, r.library);
    let _ = writeln!(
        s,
        "messages: {} in {} chunks, duration {:.3} s",
        r.messages, r.chunks, r.duration_s
    );
    let _ = writeln!(s, "goal:     {}", r.goal.as_deref().unwrap_or("(none)"));
    let _ = writeln!(s, "topics:");
    for t in &r.topics {
        let _ = writeln!(
            s,
            "  {:<45} {:<32} {:>8}  {}",
            t.topic, t.message_type, t.count, t.message_encoding
        );
    }
    if !r.cameras.is_empty() {
        let _ = writeln!(s, "cameras:");
        for c in &r.cameras {
            let _ = writeln!(
                s,
                "  {} ({}): {}x{} fx {:.3} fy {:.3} cx {:.3} cy {:.3} {} {:?}",
                c.camera_info_topic,
                c.frame_id,
                c.width,
                c.height,
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                c.distortion_model,
                c.distortion
            );
        }
    }
    if !r.images.is_empty() {
        let _ = writeln!(s, "images:");
        for (topic, what) in &r.images {
            let _ = writeln!(s, "  {topic}: {what}");
        }
    }
    if !r.joint_names.is_empty() {
        let _ = writeln!(s, "joints:");
        for (topic, names) in &r.joint_names {
            let _ = writeln!(s, "  {topic}: {}", names.join(", "));
        }
    }
    for (name, map) in &r.metadata {
        let _ = writeln!(s, "metadata {name}: {} keys", map.len());
    }
    if let Some(d) = &r.damage {
        let _ = writeln!(
            s,
            "DAMAGED at byte {} ({} record): {}\n  readable before the damage: {} messages in {} chunks",
            d.offset, d.record, d.problem, r.messages, r.chunks
        );
    }
    s
}
