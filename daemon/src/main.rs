//! `poised`: the poise control daemon. Without arguments it runs the embedded default — the
//! simulated Balboa balanced by the LQR plugin — with a live status line.

#![forbid(unsafe_code)]

use clap::Parser;
use poise_daemon::{ConfigSource, RunOptions, Signals, run};
use poise_engine::Config;
use poise_engine::plant::{PlantArg, PlantFlags, PlantSetting};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "poised", version, about = "poise real-time control daemon")]
struct Args {
    /// Configuration file (TOML); keys it leaves out keep the embedded default.
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Print the embedded default configuration and exit.
    #[arg(long)]
    print_config: bool,
    /// Validate a configuration file as the daemon would at start — values, driver,
    /// plugin directory, plugin, gains, reference, control users — and exit (0 = valid).
    #[arg(long, value_name = "FILE")]
    check_config: Option<PathBuf>,
    /// Virtual clock: run as fast as the CPU allows (simulation only).
    #[arg(long)]
    lockstep: bool,
    /// Stop after this many seconds of loop time.
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Override the instance name.
    #[arg(long)]
    instance: Option<String>,
    /// Override the simulation seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the state estimator (`[estimator] kind`): raw, complementary or kalman.
    #[arg(long, value_name = "KIND")]
    estimator: Option<poise_control::EstimatorKind>,
    /// Simulated robot only (`[sim.plant]`): KEY=VALUE gives one of its physical
    /// parameters, named as in poise_control::BalboaParams (m_p_kg, m_w_kg, l_m, r_m,
    /// i_p_kgm2, i_w_kgm2, g_mps2, motor_a_v_per_nm, motor_b_v_per_radps, motor_c_v,
    /// battery_v; SI units), `linear` or `nonlinear` the plant's kind. Repeatable. The
    /// model, the designs and the estimator keep the nominal values.
    #[arg(long, value_name = "KEY=VALUE")]
    plant: Vec<PlantArg>,
    /// Simulated robot only: KEY=FACTOR multiplies the parameter's nominal value (the
    /// model's, not the file's), e.g. m_p_kg=1.2. Repeatable; not with a --plant of the
    /// same key.
    #[arg(long, value_name = "KEY=FACTOR")]
    plant_scale: Vec<PlantSetting>,
    /// Write every sample's raw bytes to this file.
    #[arg(long, value_name = "FILE")]
    samples_out: Option<PathBuf>,
    /// Wait for this many state subscribers before the first tick.
    #[arg(long, default_value_t = 0)]
    wait_subscribers: usize,
    /// No live status line.
    #[arg(long)]
    quiet: bool,
    /// Run the real-time loop for SECS and print its timing as one JSON object.
    #[arg(long, value_name = "SECS")]
    bench: Option<f64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    poise_daemon::logging::init();
    if args.print_config {
        print!("{}", poise_engine::config::DEFAULT_TOML);
        return ExitCode::SUCCESS;
    }
    let plant = match PlantFlags::new(&args.plant, &args.plant_scale) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("poised: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(path) = &args.check_config {
        let source = ConfigSource {
            path: Some(path.clone()),
            instance: args.instance.clone(),
            seed: args.seed,
            estimator: args.estimator,
            plant,
        };
        let cfg = match source.load() {
            Ok(cfg) => cfg,
            Err(e) => {
                eprintln!("{e}");
                return ExitCode::from(2);
            }
        };
        return match poise_daemon::check(&cfg) {
            Ok(notes) => {
                println!("{}: valid", path.display());
                for n in notes {
                    println!("  {n}");
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{}: {e}", path.display());
                ExitCode::from(2)
            }
        };
    }
    let source = ConfigSource {
        path: args.config.clone(),
        instance: args.instance.clone(),
        seed: args.seed,
        estimator: args.estimator,
        plant,
    };
    let mut cfg: Config = match source.load() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("poised: {e}");
            return ExitCode::from(2);
        }
    };
    match poise_engine::run::stall_from_env() {
        Ok(Some(k)) => {
            tracing::warn!("POISE_TEST_STALL_AT_TICK: the loop stops at tick {k} (test only)")
        }
        Ok(None) => {}
        Err(e) => {
            eprintln!("poised: {e}");
            return ExitCode::from(2);
        }
    }
    if args.quiet || !std::io::stdout().is_terminal() {
        cfg.loop_.status_line = false;
    }
    if let Err(e) = cfg.validate() {
        eprintln!("poised: {e}");
        return ExitCode::from(2);
    }
    let signals = match Signals::install() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("poised: cannot install the signal handlers: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Some(secs) = args.bench
        && !(secs.is_finite() && secs > 0.0)
    {
        eprintln!("poised: --bench {secs}: must be a positive number of seconds");
        return ExitCode::from(2);
    }
    if args.bench.is_some() {
        cfg.loop_.status_line = false;
    }
    let opts = RunOptions {
        lockstep: args.lockstep,
        duration_s: args.bench.or(args.duration),
        samples_out: args.samples_out,
        wait_subscribers: args.wait_subscribers,
        bench: args.bench.is_some(),
        source,
        signals,
    };
    match run(cfg, opts) {
        Ok(s) => {
            tracing::info!("stopped after {} ticks", s.ticks);
            if let Some(b) = s.bench {
                println!("{}", b.to_json());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!("{e}");
            eprintln!("poised: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The configuration `poised ARGV` runs on the embedded default, or why it refuses.
    fn config_of(argv: &[&str]) -> Result<Config, String> {
        let a = Args::try_parse_from(std::iter::once("poised").chain(argv.iter().copied()))
            .map_err(|e| e.to_string())?;
        let plant = PlantFlags::new(&a.plant, &a.plant_scale).map_err(|e| e.to_string())?;
        ConfigSource {
            plant,
            ..ConfigSource::default()
        }
        .load()
        .map_err(|e| e.to_string())
    }

    #[test]
    fn plant_flags_reach_the_simulated_robot_only() {
        let cfg = config_of(&[
            "--plant",
            "m_p_kg=0.4",
            "--plant-scale",
            "l_m=1.5",
            "--plant",
            "linear",
        ])
        .unwrap();
        let p = cfg.plant_params();
        assert_eq!(p.m_p_kg, 0.4);
        assert_eq!(p.l_m, 1.5 * 0.023);
        assert_eq!(cfg.sim.plant.kind, poise_engine::config::PlantKind::Linear);
        let keys: Vec<_> = cfg
            .plant_differences()
            .iter()
            .map(|d| d.key.name())
            .collect();
        assert_eq!(keys, ["m_p_kg", "l_m"]);
        assert_eq!(
            poise_engine::model::Models::from_config(&cfg).c,
            poise_engine::model::Models::from_config(&Config::default()).c
        );
        assert_eq!(config_of(&[]).unwrap(), Config::default());
    }

    #[test]
    fn plant_flags_refuse_duplicates_conflicts_and_bad_values() {
        for (argv, want) in [
            (
                &["--plant", "m_p_kg=0.4", "--plant", "m_p_kg=0.5"][..],
                "--plant m_p_kg: given twice",
            ),
            (
                &["--plant-scale", "r_m=1.1", "--plant-scale", "r_m=1.2"][..],
                "--plant-scale r_m: given twice",
            ),
            (
                &["--plant", "r_m=0.05", "--plant-scale", "r_m=1.2"][..],
                "a value or a scale factor, not both",
            ),
            (
                &["--plant-scale", "r_m=0"][..],
                "--plant-scale r_m=0: a scale factor must be a positive number",
            ),
            (
                &["--plant", "g_mps2=-9.81"][..],
                "--plant g_mps2 = -9.81: must be a positive number",
            ),
            (
                &["--plant", "m_q_kg=1"][..],
                "unknown plant parameter `m_q_kg`",
            ),
            (&["--plant-scale", "linear"][..], "expected KEY=NUMBER"),
            (&["--plant", "m_p_kg=x"][..], "m_p_kg=x: not a number"),
        ] {
            let e = config_of(argv).unwrap_err();
            assert!(e.contains(want), "{argv:?} gave {e}");
        }
    }
}
