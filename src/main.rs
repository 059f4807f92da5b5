//! The `citytile` command line: parses arguments and dispatches to the library's stages.

use citytile::build::Mode;
use citytile::error::{Error, Io};
use citytile::plan::Plan;
use citytile::stages::ingest::{ingest, IngestOptions};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

/// mimalloc's per-thread heaps: glibc's malloc locked between the threads on the normals'
/// and the simplifier's small buffers and faulted back the pages it returned (issue 27). It
/// also returns large freed buffers to the system, as glibc did only with its mmap threshold
/// pinned (peak memory set by the largest tile, not by the number of tiles).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    /// Mesh one point cloud with screened Poisson (like PoissonRecon's command line) or one of
    /// the paper's other algorithms (--algorithm).
    Reconstruct(ReconstructArgs),
    /// How well a mesh fits a cloud: distances both ways, holes, manifoldness. Either
    /// `--mesh M --cloud C`, or a region file: its last build, every tile and the whole city,
    /// against the points the build was made from (also written to `<build>/eval.json`).
    Eval {
        /// A region file whose last build to evaluate.
        #[arg(
            value_name = "REGION",
            conflicts_with_all = ["mesh", "cloud"],
            required_unless_present_all = ["mesh", "cloud"]
        )]
        region: Option<PathBuf>,
        /// The mesh: a PLY, a GLB, or a 3D Tiles `tileset.json` (its leaves, in the working CRS
        /// for citytile's tilesets).
        #[arg(long, value_name = "MESH", requires = "cloud")]
        mesh: Option<PathBuf>,
        /// The cloud (.ply, .las, .laz, .xyz).
        #[arg(long, value_name = "CLOUD", requires = "mesh")]
        cloud: Option<PathBuf>,
        /// With a region: score the stitched full-resolution tiles (`meshes/`) instead of the
        /// published, simplified leaves.
        #[arg(long, requires = "region")]
        stitched: bool,
    },
    /// Texture one mesh from the posed images of a COLMAP text model (in the mesh's frame):
    /// view selection with a depth test, colour levelling, one atlas, a textured GLB.
    Texture(TextureArgs),
    /// The paper's Table I on a region: mesh every tile with each algorithm, score each
    /// against the points (μ, σ, faces, time, peak memory), and write
    /// `<build>/compare/report.html` and `report.json` with error pictures and histograms.
    Compare {
        /// The region file.
        region: PathBuf,
        /// Algorithms to compare, comma-separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "screened-poisson,poisson,ball-pivoting,greedy",
            value_parser = citytile::reconstruct::Algorithm::NAMES
        )]
        algorithms: Vec<String>,
        #[command(flatten)]
        interpolating: InterpolatingArgs,
        #[command(flatten)]
        opts: IngestArgs,
    },
    /// Serve a build over HTTP for 3D Tiles clients, with a CesiumJS viewer at `/`.
    Serve {
        /// The build folder (holds tileset.json).
        dir: PathBuf,
        /// Port (0: any free port; the address is printed).
        #[arg(long, default_value_t = 8080)]
        port: u16,
        /// Address to listen on (0.0.0.0 to let other machines in).
        #[arg(long, default_value = "127.0.0.1")]
        bind: String,
        /// CesiumJS's Build/Cesium folder for the viewer (default: $CITYTILE_CESIUM, then
        /// tools/web/node_modules/cesium).
        #[arg(long, value_name = "DIR")]
        cesium: Option<PathBuf>,
    },
    /// Run every stage: ingest, mesh (solve and stitch), LOD, 3D Tiles and glTF output, then
    /// publish the new version.
    Build {
        /// The region file.
        region: PathBuf,
        /// Do only share K of N of the tiles' solves (`K/N`, K from 0), for array jobs; `N`
        /// alone takes K from JOB_COMPLETION_INDEX (Kubernetes) or SLURM_ARRAY_TASK_ID
        /// (Slurm). Run `citytile assemble` when every shard is done.
        #[arg(long, value_name = "K/N")]
        shard: Option<String>,
        #[command(flatten)]
        opts: IngestArgs,
    },
    /// After `build --shard` jobs: solve what no shard did, stitch seams, build the LOD
    /// pyramid, write and publish the 3D Tiles.
    Assemble {
        /// The region file.
        region: PathBuf,
        #[command(flatten)]
        opts: IngestArgs,
    },
}

#[derive(Args)]
struct ReconstructArgs {
    /// Input cloud (.ply with or without normals, .las, .laz, .xyz).
    #[arg(long = "in", value_name = "CLOUD")]
    input: PathBuf,
    /// Output mesh (.ply).
    #[arg(long, value_name = "MESH")]
    out: PathBuf,
    /// Octree depth: the cube around the cloud (1.1 × its extent) gets 2^D cells per side.
    /// Default: a cell size from the point density (see --samples-per-node).
    #[arg(long, value_name = "D", conflicts_with = "cell_size", value_parser = clap::value_parser!(u32).range(1..=20))]
    depth: Option<u32>,
    /// Finest cell size in the cloud's units (m), instead of --depth.
    #[arg(long, value_name = "M")]
    cell_size: Option<f64>,
    /// Meshing algorithm.
    #[arg(long, default_value = citytile::reconstruct::AlgorithmName::NAMES[0], value_parser = citytile::reconstruct::Algorithm::NAMES)]
    algorithm: String,
    /// Screening weight α (screened-poisson; default 2; 0 = unscreened Poisson).
    #[arg(long, value_name = "A")]
    point_weight: Option<f64>,
    /// Points a cell needs for its samples to refine the next level.
    #[arg(long, default_value_t = citytile::poisson::Params::default().samples_per_node, value_name = "S")]
    samples_per_node: f32,
    /// Gauss–Seidel sweeps per level.
    #[arg(long, default_value_t = citytile::poisson::Params::default().iters, value_name = "N")]
    iters: u32,
    /// Neighbours for normal and area estimation.
    #[arg(long, default_value_t = citytile::normals::DEFAULT_NEIGHBOURS, value_name = "K")]
    neighbours: usize,
    /// How far (m) a neighbour may lie off a point's plane and still be on its surface;
    /// neighbourhoods with points further off span a crease (a wall's foot, an eave).
    #[arg(long, default_value_t = citytile::normals::DEFAULT_TOLERANCE, value_name = "M")]
    plane_tolerance: f32,
    /// Write a per-vertex `density` property (points/m²).
    #[arg(long)]
    density: bool,
    /// Drop faces with a vertex below this density (points/m²).
    #[arg(long, value_name = "PTS_PER_M2")]
    trim: Option<f32>,
    /// After trimming, drop pieces smaller than this many faces.
    #[arg(long, default_value_t = 0, value_name = "FACES")]
    min_island: usize,
    /// Remove statistical outliers further than this many σ.
    #[arg(long, value_name = "SIGMA")]
    outliers: Option<f32>,
    /// Clip the surface to the cloud's horizontal extent (aerial data: drops the apron the
    /// solver extends past the data to its box walls).
    #[arg(long)]
    crop: bool,
    /// Simplify the result to this error bound (m), its border locked, as a build publishes
    /// its leaves (`[mesh] simplify_error`, default 0.035 there). Default: no simplification.
    #[arg(long, value_name = "M")]
    simplify_error: Option<f64>,
    #[command(flatten)]
    interpolating: InterpolatingArgs,
}

#[derive(Args)]
struct TextureArgs {
    /// The mesh (.ply, .glb, or a citytile tileset.json), in the model's frame.
    #[arg(long, value_name = "MESH")]
    mesh: PathBuf,
    /// Folder of the COLMAP text model (cameras.txt, images.txt, points3D.txt).
    #[arg(long, value_name = "DIR", required_unless_present_any = ["cameras", "orthophoto"])]
    model: Option<PathBuf>,
    /// Instead of --model: a JSON or CSV file of cameras (projection matrices, or intrinsics
    /// with position and omega/phi/kappa); see the README.
    #[arg(long, value_name = "FILE", conflicts_with = "model")]
    cameras: Option<PathBuf>,
    /// Folder the model's image names are relative to (PNG, JPEG or TIFF); required with
    /// --model or --cameras.
    #[arg(long, value_name = "DIR")]
    images: Option<PathBuf>,
    /// An orthophoto in the mesh's frame (GeoTIFF, or an image with a world file), a camera
    /// looking straight down; repeat for several, alone or with --model/--cameras.
    #[arg(long, value_name = "IMAGE")]
    orthophoto: Vec<PathBuf>,
    /// Output GLB.
    #[arg(long, value_name = "GLB")]
    out: PathBuf,
    /// Use N views evenly spaced around the mesh (the paper uses 8); default: all.
    #[arg(long, value_name = "N")]
    views: Option<usize>,
    /// Weight of choice smoothing, so neighbouring faces prefer one view (0: off).
    #[arg(long, default_value_t = citytile::texture::pipeline::Method::default().smooth, value_name = "W")]
    smooth: f64,
    /// Do not level colours between views.
    #[arg(long)]
    no_levelling: bool,
    /// Largest atlas side (texels).
    #[arg(long, default_value_t = citytile::texture::atlas::AtlasOptions::default().max_size, value_name = "PX")]
    max_atlas: u32,
    /// Places a model made in another frame: world = S · R(q) · model + T.
    #[arg(
        long,
        value_name = "S,QW,QX,QY,QZ,TX,TY,TZ",
        value_delimiter = ',',
        allow_negative_numbers = true,
        conflicts_with = "control_points"
    )]
    similarity: Vec<f64>,
    /// Estimates that similarity from control points: a file of lines
    /// `model_x model_y model_z world_x world_y world_z`, at least three not on one line.
    #[arg(long, value_name = "FILE")]
    control_points: Option<PathBuf>,
    /// A coloured point cloud (LAS/LAZ, PLY, XYZ) in the mesh's frame: faces no view sees
    /// take the colour of its nearest point.
    #[arg(long, value_name = "CLOUD")]
    cloud: Option<PathBuf>,
}

/// Parameters of ball pivoting and greedy projection (MeshLab's and PCL's names).
#[derive(Args)]
struct InterpolatingArgs {
    /// ball-pivoting: ball radii in metres, comma-separated, tried in increasing order
    /// (default: 1.5, 3 and 6 × the mean nearest-neighbour distance).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "M,M,...",
        allow_negative_numbers = true
    )]
    radii: Vec<f64>,
    /// ball-pivoting: points closer than this fraction of the smallest radius to an earlier
    /// point are dropped.
    #[arg(long, default_value_t = citytile::ball_pivoting::Params::default().clustering, value_name = "FRACTION")]
    clustering: f64,
    /// ball-pivoting: largest angle between neighbouring faces' normals (degrees).
    #[arg(long, default_value_t = citytile::ball_pivoting::Params::default().angle, value_name = "DEG")]
    angle: f64,
    /// greedy: neighbourhood radius as a multiple of the nearest neighbour's distance.
    #[arg(long, default_value_t = citytile::greedy::Params::default().mu)]
    mu: f64,
    /// greedy: neighbours considered per point.
    #[arg(long, default_value_t = citytile::greedy::Params::default().max_neighbours, value_name = "N")]
    max_neighbours: usize,
    /// greedy: largest edge length in metres (0: 10 × the mean nearest-neighbour distance).
    #[arg(long, default_value_t = citytile::greedy::Params::default().search_radius, value_name = "M")]
    search_radius: f64,
    /// greedy: smallest triangle angle (degrees).
    #[arg(long, default_value_t = citytile::greedy::Params::default().min_angle, value_name = "DEG")]
    min_angle: f64,
    /// greedy: largest triangle angle (degrees).
    #[arg(long, default_value_t = citytile::greedy::Params::default().max_angle, value_name = "DEG")]
    max_angle: f64,
    /// greedy: largest angle between a point's normal and a neighbour's (degrees).
    #[arg(long, default_value_t = citytile::greedy::Params::default().max_surface_angle, value_name = "DEG")]
    max_surface_angle: f64,
    /// greedy: the normals are not consistently oriented (compare them up to sign).
    #[arg(long)]
    inconsistent_normals: bool,
}

impl InterpolatingArgs {
    /// The algorithm `name` with these parameters.
    fn algorithm(&self, name: &str) -> Result<citytile::reconstruct::Algorithm, Error> {
        use citytile::reconstruct::Algorithm;
        let (alg, _) = Algorithm::named(name).map_err(Error::Input)?;
        Ok(match alg {
            Algorithm::BallPivoting(_) => {
                Algorithm::BallPivoting(citytile::ball_pivoting::Params {
                    radii: self.radii.clone(),
                    clustering: self.clustering,
                    angle: self.angle,
                })
            }
            Algorithm::Greedy(_) => Algorithm::Greedy(citytile::greedy::Params {
                mu: self.mu,
                max_neighbours: self.max_neighbours,
                search_radius: self.search_radius,
                min_angle: self.min_angle,
                max_angle: self.max_angle,
                max_surface_angle: self.max_surface_angle,
                normal_consistency: !self.inconsistent_normals,
            }),
            other => other,
        })
    }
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

impl IngestArgs {
    fn ingest(&self) -> IngestOptions {
        IngestOptions {
            memory: self.memory,
            batch: self.batch as usize,
            wait: false,
        }
    }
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
    if g.threads == Some(0) {
        return Err(Error::Input("--threads must be at least 1".into()));
    }
    // Worker stacks of 64 MiB (address space; pages are committed as used): LASzip decodes
    // GPS times recursively, one frame per sequence switch, and fuzzed files went deeper than
    // the default 2 MiB.
    rayon::ThreadPoolBuilder::new()
        .num_threads(g.threads.unwrap_or(0))
        .stack_size(citytile::cloud::las::DECODER_STACK)
        .build_global()
        .map_err(|e| Error::Internal(format!("thread pool: {e}")))?;
    match &cli.command {
        Command::Plan { region } => plan(g, region)?,
        Command::Reconstruct(a) => reconstruct(g, a)?,
        Command::Texture(a) => texture(g, a)?,
        Command::Compare {
            region,
            algorithms,
            interpolating,
            opts,
        } => compare(g, region, algorithms, interpolating, opts)?,
        Command::Eval {
            region: Some(region),
            stitched,
            ..
        } => eval_region(g, region, *stitched)?,
        Command::Eval {
            mesh: Some(mesh),
            cloud: Some(cloud),
            ..
        } => eval_files(g, mesh, cloud)?,
        Command::Eval { .. } => {
            return Err(Error::Input(
                "eval needs a region file, or both --mesh and --cloud".into(),
            ))
        }
        Command::Serve {
            dir,
            port,
            bind,
            cesium,
        } => serve(g, dir, *port, bind, cesium.as_deref())?,
        Command::Ingest { region, opts } => {
            let region = citytile::config::load(region)?;
            let plan = Plan::prepare(&region)?;
            let pb = progress(g);
            let summary = ingest(&plan, &opts.ingest(), &pb)?;
            pb.finish_and_clear();
            if g.json {
                let v = serde_json::json!({ "command": "ingest", "ingest": summary });
                println!("{}", serde_json::to_string_pretty(&v).expect("json"));
            } else if !g.quiet {
                print!("{}", summary.render_text());
            }
        }
        Command::Build {
            region,
            shard,
            opts,
        } => {
            let mode = match shard {
                Some(s) => Mode::Shard(
                    tiling::Shard::parse(s, |k| std::env::var(k).ok()).map_err(Error::Input)?,
                ),
                None => Mode::Full,
            };
            build(g, region, mode, opts)?;
        }
        Command::Assemble { region, opts } => build(g, region, Mode::Assemble, opts)?,
    }
    Ok(())
}

/// `plan`: the region's plan and what a build would redo.
fn plan(g: &Global, region: &std::path::Path) -> Result<(), Error> {
    let region = citytile::config::load(region)?;
    let plan = Plan::prepare(&region)?;
    let forecast = citytile::build::forecast(&region, &plan)?;
    if g.json {
        let mut v = serde_json::to_value(plan.report()).expect("json");
        v["rebuild"] = serde_json::to_value(&forecast).expect("json");
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
    } else {
        print!("{}{}", plan.render_text(), forecast.render_text());
    }
    Ok(())
}

/// `texture`: the flags checked, one mesh textured into a GLB.
fn texture(g: &Global, a: &TextureArgs) -> Result<(), Error> {
    {
        if !(a.smooth >= 0.0 && a.smooth.is_finite()) {
            return Err(Error::Input(format!(
                "--smooth {}: give a weight ≥ 0",
                a.smooth
            )));
        }
        if !(64..=16384).contains(&a.max_atlas) {
            return Err(Error::Input(format!(
                "--max-atlas {}: give a side from 64 to 16384 texels",
                a.max_atlas
            )));
        }
        use citytile::texture::similarity::Similarity;
        let similarity = match (&a.similarity[..], &a.control_points) {
            ([], None) => None,
            (v, None) if v.len() == 8 => Some(
                Similarity::from_values(v)
                    .map_err(|e| Error::Input(format!("--similarity: {e}")))?,
            ),
            ([], Some(f)) => {
                let (m, w) = citytile::texture::similarity::read_control_points(f)?;
                Some(Similarity::from_control_points(&m, &w).map_err(|e| Error::input(f, e))?)
            }
            _ => {
                return Err(Error::Input(
                    "--similarity takes eight numbers: S,QW,QX,QY,QZ,TX,TY,TZ".into(),
                ))
            }
        };
        use citytile::texture::pipeline::CameraSource;
        let cameras = match (&a.model, &a.cameras) {
            (Some(m), _) => Some(CameraSource::Colmap(m.clone())),
            (None, Some(f)) => Some(CameraSource::File(f.clone())),
            (None, None) => None,
        };
        if cameras.is_some() && a.images.is_none() {
            return Err(Error::Input(
                "--images: give the folder the cameras' image names are relative to".into(),
            ));
        }
        let job = citytile::texture_command::TextureJob {
            mesh: a.mesh.clone(),
            cameras,
            images: a.images.clone().unwrap_or_default(),
            orthophotos: a.orthophoto.clone(),
            out: a.out.clone(),
            views: a.views,
            smooth: a.smooth,
            level: !a.no_levelling,
            max_atlas: a.max_atlas,
            similarity,
            cloud: a.cloud.clone(),
        };
        let r = citytile::texture_command::texture_mesh(&job)?;
        if g.json {
            let v = serde_json::json!({"command": "texture", "out": a.out, "summary": r});
            println!("{}", serde_json::to_string_pretty(&v).expect("json"));
        } else if !g.quiet {
            print!("{}", r.render_text(&a.out));
        }
    }
    Ok(())
}

/// `eval --mesh --cloud`: distances both ways, holes and manifoldness.
fn eval_files(g: &Global, mesh: &std::path::Path, cloud: &std::path::Path) -> Result<(), Error> {
    let m = citytile::mesh_file::read_mesh_file(mesh)?;
    let c = citytile::cloud::read_cloud(cloud)?;
    if c.points.is_empty() {
        return Err(Error::input(cloud, "the cloud has no points"));
    }
    let r = citytile::eval::evaluate(&m, &c.points);
    if g.json {
        println!("{}", serde_json::to_string_pretty(&r).expect("json"));
    } else if !g.quiet {
        print!("{}", r.render_text());
    }
    Ok(())
}

/// `serve`: the build folder over HTTP with the CesiumJS viewer, until stopped.
fn serve(
    g: &Global,
    dir: &std::path::Path,
    port: u16,
    bind: &str,
    cesium: Option<&std::path::Path>,
) -> Result<(), Error> {
    let cesium = citytile::serve::find_cesium(cesium);
    if cesium.is_none() {
        tracing::warn!("CesiumJS not found: the viewer page will say how to install it");
    }
    let running = citytile::serve::start(&citytile::serve::ServeOptions {
        dir: dir.to_path_buf(),
        bind: bind.to_string(),
        port,
        cesium,
    })?;
    if g.json {
        println!("{}", serde_json::json!({ "url": running.url, "dir": dir }));
    } else {
        println!("serving {} at {}", dir.display(), running.url);
        println!("tileset: {}tileset.json (Ctrl-C stops)", running.url);
    }
    use std::io::Write;
    let _ = std::io::stdout().flush();
    loop {
        std::thread::park();
    }
}

/// `build` (whole, one shard, or assemble): runs it, prints the summary, returns its error.
fn build(g: &Global, region: &std::path::Path, mode: Mode, opts: &IngestArgs) -> Result<(), Error> {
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
    let (report, result) = citytile::build::run(&region, &plan, mode, &opts.ingest(), &pb);
    pb.finish_and_clear();
    if g.json {
        if result.is_ok() {
            println!("{}", serde_json::to_string_pretty(&report).expect("json"));
        }
    } else if !g.quiet {
        print!("{}", report.render_text());
    }
    result
}

/// `eval region.toml`: every tile and the whole city; a table, or the JSON with `--json`.
fn compare(
    g: &Global,
    region: &std::path::Path,
    algorithms: &[String],
    interpolating: &InterpolatingArgs,
    opts: &IngestArgs,
) -> Result<(), Error> {
    let region = citytile::config::load(region)?;
    let plan = Plan::prepare(&region)?;
    let mesh = citytile::stages::mesh::MeshOptions::from_region(&region)?;
    let max_gap = citytile::coverage::max_gap(&region)?;
    let mut list = Vec::new();
    for name in algorithms {
        let (_, weight) = citytile::reconstruct::Algorithm::named(name).map_err(Error::Input)?;
        // screened-poisson keeps the region's point_weight; poisson is unscreened.
        let weight = weight.filter(|w| *w == 0.0);
        list.push((name.clone(), interpolating.algorithm(name)?, weight));
    }
    let pb = progress(g);
    ingest(&plan, &opts.ingest(), &pb)?;
    let r = citytile::compare::compare(&plan, &mesh, max_gap, &list, &pb)?;
    pb.finish_and_clear();
    if g.json {
        println!("{}", serde_json::to_string_pretty(&r).expect("json"));
    } else if !g.quiet {
        print!("{}", citytile::compare::table(&r));
        println!("report: {}/report.html", r.dir);
    }
    Ok(())
}

fn eval_region(g: &Global, region: &std::path::Path, stitched: bool) -> Result<(), Error> {
    let region = citytile::config::load(region)?;
    let plan = Plan::prepare(&region)?;
    let lod = citytile::stages::lod::LodOptions::from_region(&region)?;
    let pb = progress(g);
    let r = citytile::region_eval::evaluate_region(&plan, lod.surface_rule, stitched, &pb)?;
    pb.finish_and_clear();
    if g.json {
        println!("{}", serde_json::to_string_pretty(&r).expect("json"));
        return Ok(());
    }
    if !g.quiet {
        print!("{}", r.render_text(&plan.out_dir.join("eval.json")));
    }
    Ok(())
}

fn reconstruct(g: &Global, a: &ReconstructArgs) -> Result<(), Error> {
    use citytile::reconstruct::{Resolution, Settings};
    let t = std::time::Instant::now();
    let resolution = match (a.depth, a.cell_size) {
        (_, Some(c)) if !(c.is_finite() && c > 0.0) => {
            return Err(Error::Input(format!(
                "--cell-size {c}: give a positive size in metres"
            )))
        }
        (_, Some(c)) => Resolution::CellSize(c),
        (Some(d), None) => Resolution::Depth(d),
        (None, None) => Resolution::Auto,
    };
    let algorithm = a.interpolating.algorithm(&a.algorithm)?;
    let (_, implied_weight) =
        citytile::reconstruct::Algorithm::named(&a.algorithm).map_err(Error::Input)?;
    let point_weight = match (implied_weight, a.point_weight) {
        (Some(0.0), Some(w)) if w != 0.0 => {
            return Err(Error::Input(format!(
                "--point-weight {w}: --algorithm poisson is unscreened (weight 0); use \
                 --algorithm screened-poisson for a screening weight"
            )))
        }
        (None, Some(_)) => {
            return Err(Error::Input(format!(
                "--point-weight is a Poisson setting; --algorithm {} does not take it",
                a.algorithm
            )))
        }
        (_, Some(w)) => w,
        (w, None) => w.unwrap_or(0.0),
    };
    if point_weight < 0.0 || !point_weight.is_finite() {
        return Err(Error::Input(format!(
            "--point-weight {point_weight}: give a number ≥ 0"
        )));
    }
    if !(a.plane_tolerance.is_finite() && a.plane_tolerance > 0.0) {
        return Err(Error::Input(format!(
            "--plane-tolerance {}: give a distance > 0 in metres (about 2.5 times the range noise)",
            a.plane_tolerance
        )));
    }
    if let Some(e) = a.simplify_error.filter(|e| !(e.is_finite() && *e > 0.0)) {
        return Err(Error::Input(format!(
            "--simplify-error {e}: give a distance > 0 in metres (a build's default is {})",
            citytile::config::DEFAULT_SIMPLIFY_ERROR
        )));
    }
    let settings = Settings {
        resolution,
        poisson: citytile::poisson::Params {
            point_weight,
            samples_per_node: a.samples_per_node,
            iters: a.iters,
            ..Default::default()
        },
        k: a.neighbours,
        plane_tolerance: a.plane_tolerance,
        outlier_std: a.outliers,
        density: a.density,
        trim: a.trim,
        min_island: a.min_island,
        bounds: None,
        clip: None,
        cube: None,
    };
    let cloud = citytile::cloud::read_cloud(&a.input)?;
    tracing::info!(points = cloud.points.len(), "read {}", a.input.display());
    let mut settings = settings;
    if a.crop {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in cloud
            .points
            .iter()
            .filter(|p| p.iter().all(|c| c.is_finite()))
        {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo[2], hi[2]) = (f64::NEG_INFINITY, f64::INFINITY);
        settings.clip = Some((lo, hi));
    }
    let (mut mesh, mut report) = citytile::reconstruct::reconstruct_with(
        &cloud.points,
        cloud.normals.as_deref(),
        &settings,
        &algorithm,
    )
    .map_err(|e| Error::Input(format!("{}: {e}", a.input.display())))?;
    if let Some(e) = a.simplify_error {
        let s = citytile::simplify::to_error(&mesh, None, e);
        tracing::info!(
            faces = mesh.faces.len(),
            simplified = s.mesh.faces.len(),
            estimate = s.estimate,
            "simplified to {e} m"
        );
        mesh = s.mesh;
        report.faces = mesh.faces.len();
        report.vertices = mesh.vertices.len();
    }
    if mesh.faces.is_empty() {
        tracing::warn!("{}: the reconstruction is empty", a.input.display());
    }
    let comment = format!("citytile {} reconstruct", env!("CARGO_PKG_VERSION"));
    let mut bytes = Vec::new();
    citytile::mesh::ply::write(&mut bytes, &mesh, &comment).expect("in-memory write");
    tiling::atomic::write_atomic(&a.out, &bytes).map_err(|e| Error::io(Io::Write, &a.out, e))?;
    let seconds = t.elapsed().as_secs_f64();
    if g.json {
        let v = serde_json::json!({"command": "reconstruct", "algorithm": a.algorithm, "out": a.out, "seconds": seconds, "report": report});
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
    } else if !g.quiet {
        let grid = if report.solver.levels > 0 {
            format!(
                " (cell {:.4} m, {} levels)",
                report.solver.cell, report.solver.levels
            )
        } else {
            String::new()
        };
        println!(
            "{} points → {} faces, {} vertices by {}{grid} in {seconds:.2} s → {}",
            report.input_points,
            report.faces,
            report.vertices,
            a.algorithm,
            a.out.display()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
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
