//! The `citytile` command line: parses arguments and dispatches to the library's stages.

use citytile::error::Error;
use citytile::ingest::{ingest, IngestOptions};
use citytile::plan::Plan;
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

/// Turns city-scale point clouds into streamable, georeferenced 3D cities (3D Tiles).
#[derive(Parser)]
#[command(name = "citytile", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    global: Global,
}

#[derive(Args)]
struct Global {
    /// More log output on stderr (-v info, -vv debug, -vvv trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// No progress bars and no logs except errors.
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Print one JSON object on stdout instead of text (errors too, as {"error": …}).
    #[arg(long, global = true)]
    json: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N")]
    threads: Option<usize>,
}

#[derive(Subcommand)]
enum Command {
    /// Show the tile grid, the sources and what a build would do, reading only headers.
    Plan {
        /// The region file.
        region: PathBuf,
    },
    /// Stream every source into the chunk store (one memory-mappable file per tile).
    Ingest {
        /// The region file.
        region: PathBuf,
        #[command(flatten)]
        opts: IngestArgs,
    },
    /// Run every stage of the pipeline that this release has (now: ingest).
    Build {
        /// The region file.
        region: PathBuf,
        #[command(flatten)]
        opts: IngestArgs,
    },
}

#[derive(Args)]
struct IngestArgs {
    /// Memory budget for buffers, e.g. 512MiB or 2GiB.
    #[arg(long, default_value = "2GiB", value_parser = parse_bytes)]
    memory: u64,
    /// Points read per batch (output does not depend on it).
    #[arg(long, default_value_t = 65536, value_parser = clap::value_parser!(u32).range(1..=16_777_216))]
    batch: u32,
}

fn parse_bytes(s: &str) -> Result<u64, String> {
    let b: bytesize::ByteSize = s
        .parse()
        .map_err(|e| format!("`{s}` is not a size such as 512MiB or 2GiB: {e}"))?;
    if b.as_u64() < 64 << 20 {
        return Err(format!("`{s}` is too small; give at least 64MiB"));
    }
    Ok(b.as_u64())
}

fn init_logs(g: &Global) {
    let level = if g.quiet {
        "error"
    } else {
        match g.verbose {
            0 => "warn",
            1 => "info",
            2 => "debug",
            _ => "trace",
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

fn progress(g: &Global) -> ProgressBar {
    if g.quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:>15} [{elapsed_precise}] {wide_bar} {human_pos}/{human_len} points ({per_sec:0}, {eta})",
        )
        .expect("valid template"),
    );
    pb
}

fn run(cli: &Cli) -> Result<(), Error> {
    let g = &cli.global;
    if let Some(n) = g.threads {
        if n == 0 {
            return Err(Error::Input("--threads must be at least 1".into()));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| Error::Internal(format!("thread pool: {e}")))?;
    }
    match &cli.command {
        Command::Plan { region } => {
            let region = citytile::config::load(region)?;
            let plan = Plan::prepare(&region)?;
            if g.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&plan.report()).expect("json")
                );
            } else {
                print!("{}", plan.render_text());
            }
        }
        Command::Ingest { region, opts } | Command::Build { region, opts } => {
            let is_build = matches!(cli.command, Command::Build { .. });
            let region = citytile::config::load(region)?;
            let plan = Plan::prepare(&region)?;
            tracing::info!(
                "region {}: {} source(s), {} tile(s), store {}",
                plan.name,
                plan.sources.len(),
                plan.tiles.len(),
                plan.store_dir().display()
            );
            let pb = progress(g);
            let options = IngestOptions {
                memory: opts.memory,
                batch: opts.batch as usize,
            };
            let summary = ingest(&plan, &options, &pb)?;
            pb.finish_and_clear();
            let skipped = if is_build {
                vec!["mesh", "seams", "lod", "tiles3d"]
            } else {
                vec![]
            };
            if g.json {
                let v = serde_json::json!({
                    "command": if is_build { "build" } else { "ingest" },
                    "ingest": summary,
                    "stages_not_in_this_release": skipped,
                });
                println!("{}", serde_json::to_string_pretty(&v).expect("json"));
            } else if !g.quiet {
                println!(
                    "ingested {} points from {} source(s) into {} tile(s) ({} stored with skirts) in {:.2} s ({:.0} points/s)",
                    summary.points_read,
                    summary.sources,
                    summary.tiles,
                    summary.points_stored,
                    summary.seconds,
                    summary.points_per_second
                );
                println!(
                    "dropped: {} outside the region, {} invalid, {} by class; chunks written {}, kept {}",
                    summary.dropped_outside,
                    summary.dropped_invalid,
                    summary.dropped_class,
                    summary.chunks_written,
                    summary.chunks_reused
                );
                println!("store: {}", summary.store);
                if is_build {
                    println!(
                        "note: meshing, seams, LOD and 3D Tiles output are not in this release yet"
                    );
                }
            }
        }
    }
    Ok(())
}

/// glibc raises its mmap threshold each time a large block is freed, after which large
/// buffers come from the heap and are never returned: peak memory then creeps up with the
/// number of tiles processed. A fixed 1 MiB threshold keeps large buffers in their own mappings,
/// returned on free, so peak memory depends on the largest tile, not on the city.
fn pin_malloc_mmap_threshold() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt is called once, before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}

fn main() -> ExitCode {
    pin_malloc_mmap_threshold();
    let cli = Cli::parse();
    init_logs(&cli.global);
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if cli.global.json {
                let v = serde_json::json!({"error": e.to_string(), "exit_code": e.exit_code()});
                println!("{v}");
            }
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
