//! `ropa merge --out DIR SHARD_DIR…`: join the outputs of `ropa augment --shard I/N` runs
//! ([`crate::pipeline::merge`]). Exit 0 when merged, 2 when a shard is refused (it is named).

use std::path::PathBuf;

/// Flags of `ropa merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The merged output directory (new or empty).
    #[arg(long)]
    pub out: PathBuf,
    /// The shards' --out directories (every shard of one run, in any order).
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
}

/// Run `ropa merge`.
pub fn run(args: &MergeArgs) -> anyhow::Result<()> {
    let r = crate::pipeline::merge::merge(&args.out, &args.shards)?;
    println!(
        "merged {} shard(s): {} episode(s), {} file(s) into {} (manifest: {}/manifest.json)",
        r.shards,
        r.episodes,
        r.files,
        args.out.display(),
        args.out.display()
    );
    Ok(())
}
