//! `talus`: the companion-computer command line. Arguments are parsed here, work happens in the library.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;
use talus_companion::demo;

#[derive(Parser)]
#[command(name = "talus", version, about = "Heap volumes from a depth camera, on the fly")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Synthesize the seed paper's test bed (mason sand heaps of 4-25 L under a ZED Mini at 1 m) and
    /// measure it against the exact volumes.
    Demo {
        /// Hover frames fused per heap.
        #[arg(long, default_value_t = 3)]
        frames: u64,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("talus: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo { frames } => {
            println!(
                "Test bed: mason sand cones at 34 deg, ZED Mini 1280x720 from 1.0 m, {frames} frames fused per heap"
            );
            println!(
                "{:>6} {:>10} {:>10} {:>9} {:>9} {:>9} {:>8}",
                "heap", "truth L", "measured L", "error %", "sigma L", "infill %", "ground"
            );
            let mut sum = 0.0;
            let mut worst = 0.0f64;
            let mut inside = 0;
            let rows = demo::run(frames, |r| {
                let m = &r.measured;
                let err = (m.volume_m3 - r.truth_m3) / r.truth_m3 * 100.0;
                println!(
                    "{:>4.0} L {:>10.3} {:>10.3} {:>+9.3} {:>9.3} {:>9.2} {:>8}",
                    r.litres,
                    r.truth_m3 * 1e3,
                    m.volume_m3 * 1e3,
                    err,
                    m.sigma_m3 * 1e3,
                    m.infilled_fraction() * 100.0,
                    m.ground.mode.name()
                );
            })?;
            for r in &rows {
                let e = (r.measured.volume_m3 - r.truth_m3).abs();
                sum += e / r.truth_m3;
                worst = worst.max(e / r.truth_m3);
                inside += usize::from(e <= 2.0 * r.measured.sigma_m3);
            }
            println!(
                "mean |error| {:.3} %, max {:.3} % (seed paper: 4.49 % mean, 9.8 % max); truth within 2 sigma: {}/{}",
                100.0 * sum / rows.len() as f64,
                100.0 * worst,
                inside,
                rows.len()
            );
            Ok(())
        }
    }
}
