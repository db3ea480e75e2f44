//! `bevgraph`: one front-camera image to a bird's-eye-view lane graph and objects.
//!
//! The only crate that parses arguments, reads the environment and installs the logger.
//! Libraries return typed errors; here they get context and the process an exit code:
//! 0 on success, 1 when the work failed (bad input, I/O), 2 for a bad command line.

mod bench;
mod bench_model;
mod bench_ort;
mod bench_train;
mod demo_cmd;
mod eval_cmd;
mod export_cmd;
mod export_map_cmd;
mod import_cmd;
mod predict_cmd;
mod predict_engine;
mod prepare_cmd;
mod report;
mod synth_cmd;
mod train_cmd;
mod viz_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// bevgraph: structured bird's-eye-view traffic scenes (lane graph + objects) from one
/// front-camera image, after Can et al., ICCV 2021.
#[derive(Debug, Parser)]
#[command(name = "bevgraph", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// More log output on stderr (-v: debug, -vv: trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the whole system on the embedded default: synthesise a fresh validation set,
    /// predict with the demo model, evaluate (stsu-v1, openlane-v2), write the HTML report.
    #[command(after_help = demo_cmd::EXAMPLES)]
    Demo(demo_cmd::DemoArgs),
    /// Evaluate predicted scenes against ground truth (protocol stsu-v1 or openlane-v2).
    #[command(after_help = eval_cmd::EXAMPLES)]
    Eval(eval_cmd::EvalArgs),
    /// Export a checkpoint as an ONNX model (for ONNX Runtime: `predict --engine ort`).
    #[command(after_help = export_cmd::EXAMPLES)]
    Export(export_cmd::ExportArgs),
    /// Write scenes as map files for planners and map tools: Lanelet2 (OSM XML), OpenDRIVE
    /// or GeoJSON, one per scene.
    #[command(after_help = export_map_cmd::EXAMPLES)]
    ExportMap(export_map_cmd::ExportMapArgs),
    /// Import a model of another code base (`import stsu`: the STSU reference code's
    /// checkpoints, e.g. its published transformer.pth).
    #[command(subcommand, after_help = import_cmd::EXAMPLES)]
    Import(import_cmd::ImportCommand),
    /// Predict scenes from camera images (files or a dataset's samples) with a checkpoint.
    #[command(after_help = predict_cmd::EXAMPLES)]
    Predict(predict_cmd::PredictArgs),
    /// Prepare a real dataset (nuScenes, Argoverse 2) in the one dataset format: ground
    /// truth by the paper's protocol, parallel and resumable.
    #[command(subcommand, after_help = prepare_cmd::EXAMPLES)]
    Prepare(prepare_cmd::PrepareCommand),
    /// Write synthetic worlds in the nuScenes format (tables, CAM_FRONT images, map
    /// expansion with arcline lanes), e.g. to try `prepare nuscenes` or nuscenes-devkit.
    #[command(after_help = prepare_cmd::EXPORT_EXAMPLES)]
    ExportNuscenes(prepare_cmd::ExportNuscenesArgs),
    /// Generate a synthetic dataset: road worlds rendered from a front camera, with exact
    /// ground truth.
    #[command(after_help = synth_cmd::EXAMPLES)]
    Synth(synth_cmd::SynthArgs),
    /// Train a model on a dataset (AdamW, validation with stsu-v1, best / last checkpoints,
    /// --resume).
    #[command(after_help = train_cmd::EXAMPLES)]
    Train(train_cmd::TrainArgs),
    /// Draw scenes: the BEV of predictions (junctions merged) beside the ground truth, and
    /// the camera image with the scene projected onto it.
    #[command(after_help = viz_cmd::EXAMPLES)]
    Viz(viz_cmd::VizArgs),
    /// Benchmarks of bevgraph's own components.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose);
    let result = match cli.command {
        Command::Demo(args) => demo_cmd::run(&args),
        Command::Eval(args) => eval_cmd::run(&args),
        Command::Export(args) => export_cmd::run(&args),
        Command::ExportMap(args) => export_map_cmd::run(&args),
        Command::Import(cmd) => import_cmd::run(&cmd),
        Command::Predict(args) => predict_cmd::run(&args),
        Command::Prepare(cmd) => prepare_cmd::run(&cmd),
        Command::ExportNuscenes(args) => prepare_cmd::run_export(&args),
        Command::Synth(args) => synth_cmd::run(&args),
        Command::Train(args) => train_cmd::run(&args),
        Command::Viz(args) => viz_cmd::run(&args),
        Command::Bench(cmd) => bench::run(&cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(1)
        }
    }
}

/// `print!` that does not panic when stdout is closed (`bevgraph ... | head`): output to a
/// closed pipe is dropped, and the command still finishes its work and its files.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// `println!` without the panic on a closed stdout; see [`out!`].
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// The `--threads` convention of every command: 0 means all available cores.
pub fn resolve_threads(requested: usize) -> usize {
    if requested == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        requested
    }
}

fn init_logging(verbose: u8) {
    use tracing_subscriber::filter::LevelFilter;
    let level = match verbose {
        0 => LevelFilter::WARN,
        1 => LevelFilter::DEBUG,
        _ => LevelFilter::TRACE,
    };
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_max_level(level)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .try_init();
}
