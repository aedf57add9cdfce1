//! `poise bench`: the benchmarks — wake-up latency of the loop next to cyclictest
//! ([`latency`]), the whole daemon against cyclictest over alternating rounds
//! ([`daemon`]), the latency of a gain swap ([`swap`]), the wall time of lockstep
//! experiments and the recorder's cost ([`record`]), and the robot path's frame → command
//! latency on the emulated robot ([`serial`]), the estimators' error against the
//! simulated plant's truth ([`estimator`]), data-driven design window by window ([`dd`]),
//! autotune on robots that differ from the model ([`autotune`]), and whether anything grows over a long run with
//! clients coming and going ([`soak`]); `bench foxglove`, `bench zenoh` and `bench ros2` are
//! the bridges' own (`poise-foxglove bench`, `poise-zenoh bench`, `poise-ros2 bench`), run as external commands.

pub mod autotune;
pub mod daemon;
pub mod dd;
pub mod estimator;
pub mod latency;
mod median;
pub mod record;
pub mod serial;
pub mod soak;
pub mod swap;

use crate::error::CliError;
use crate::external::{self, Mode};
use clap::Subcommand;
use poise_client::Target;

/// The benchmarks.
#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Wake-up latency of the real-time loop, next to cyclictest.
    Loop {
        /// Length of the run [s].
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        /// Loop rate [Hz].
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Do not run cyclictest alongside.
        #[arg(long)]
        no_cyclictest: bool,
    },
    /// The whole daemon's wake-up latency against cyclictest's: alternating rounds of
    /// `cyclictest -m` and `poised --bench`, medians over rounds and their ratios.
    Daemon {
        /// Rounds (one cyclictest and one poised run each).
        #[arg(long, default_value_t = 3)]
        rounds: u32,
        /// Length of each run [s].
        #[arg(long, default_value_t = 10)]
        seconds: u64,
        /// Loop rate [Hz].
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Both SCHED_FIFO at the same priority (needs root or CAP_SYS_NICE).
        #[arg(long)]
        fifo: bool,
        /// Extra poised config, `section.key=value` (TOML value), e.g. `realtime.cpu=1`.
        #[arg(long = "set")]
        set: Vec<String>,
        /// Readers attached to every poised run, subscribed before its first tick:
        /// `record` (an MCAP recording), `watch` (a live view), `foxglove` (the bridge and a
        /// client reading), `zenoh` (the bridge and three remote watchers), `ros2` (the
        /// bridge and two Cyclone DDS readers); comma-separated.
        #[arg(long, value_enum, value_delimiter = ',')]
        attach: Vec<daemon::Attach>,
        /// Another poised configuration in every round, `NAME:KEY=VALUE;…` (keys over
        /// --set; `attach=record+watch` or `attach=none` overrides --attach).
        #[arg(long = "variant", value_name = "NAME:KEY=VALUE;…")]
        variants: Vec<String>,
    },
    /// Latency of a gain swap: request sent -> tick applied, and the CLI round trip.
    /// Starts its own daemon (simulated robot, real time) unless --attach.
    Swap {
        /// Swaps over the control service.
        #[arg(long, default_value_t = 1000)]
        count: usize,
        /// Swaps through the CLI (`poise gains set`, one process each); default: --count.
        #[arg(long)]
        cli_count: Option<usize>,
        /// Swap the gains of the running daemon of --instance instead of starting one.
        #[arg(long)]
        attach: bool,
        /// The own daemon's loop SCHED_FIFO at 80 and its service thread at 79
        /// (`realtime.service_priority`), the direct swaps' client at 78 (needs root or
        /// CAP_SYS_NICE).
        #[arg(long, conflicts_with = "attach")]
        fifo: bool,
        /// Another `poise` binary (an older build, say) whose CLI round trips are measured
        /// beside this one's, in alternating rounds of 20 calls.
        #[arg(long, value_name = "PATH")]
        compare_cli: Option<std::path::PathBuf>,
    },
    /// Wall time of lockstep experiments (embedded daemon, virtual clock).
    Experiment {
        /// Runs to time.
        #[arg(long, default_value_t = 5)]
        runs: u32,
        /// Robot time per run [s].
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
    },
    /// Frame arrival -> command written on `poise fakebot`, paced by frames and
    /// free-running, side by side.
    Serial {
        /// Length of each run [s].
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Run the daemon with `[realtime] sched_fifo = true`.
        #[arg(long)]
        fifo: bool,
    },
    /// The three estimators against the simulated plant's truth (RMS of θ̂ − θ and φ̂̇ − φ̇,
    /// the Kalman filter's pitch zero), and the wheel-angle error a pitch offset leaves
    /// with each (Bessel 0.6, thesis-tracking, lockstep).
    Estimator {
        /// Seed of every run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Robot time per run [s].
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
        /// The IMU's mounting offset of the second table [deg].
        #[arg(long, default_value_t = 8.45)]
        pitch_offset_deg: f64,
        /// Measurement noise of the second table [deg].
        #[arg(long, default_value_t = 0.5)]
        noise_deg: f64,
    },
    /// `poise foxglove`: messages per second to each client with no loss, and the
    /// bridge's CPU per client, at each loop rate (runs `poise-foxglove bench`; its
    /// --help shows the options).
    #[command(disable_help_flag = true)]
    Foxglove {
        /// poise-foxglove bench's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// `poise ros2`: the rate and tick → reader latency at a Cyclone DDS reader, and the
    /// bridge's CPU (runs `poise-ros2 bench`; its --help shows the options).
    #[command(disable_help_flag = true)]
    Ros2 {
        /// poise-ros2 bench's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Resource growth over a long run: a real daemon, a rotating recorder, a watch and a
    /// churn of CLI calls and subscribers (some killed); start, end and slope of RSS, file
    /// descriptors, threads and iceoryx2 files, with a growth verdict per series.
    Soak {
        /// Length of the run [s].
        #[arg(long, default_value_t = 3600.0)]
        seconds: f64,
        /// Seconds between samples (default: the run / 720, between 1 and 5 s).
        #[arg(long)]
        sample_every: Option<f64>,
        /// The recorder's --split-every [s] (default: the run / 60, between 2 and 60 s).
        #[arg(long)]
        split_every: Option<f64>,
        /// The recorder's --keep-files.
        #[arg(long, default_value_t = 3)]
        keep_files: u32,
        /// The daemon's `[service] history_len` (default: its own, 1000 sets); the churn
        /// sets about 25 a minute, so a small one is full within the warm-up.
        #[arg(long)]
        history_len: Option<usize>,
    },
    /// Autotune on N simulated robots drawn around the model, in lockstep on every core:
    /// J of the nominal design, of the oracle (the target on each robot's exact model) and
    /// after autotune, on one fixed evaluation run each.
    Autotune(autotune::BenchAutotuneArgs),
    /// Data-driven design on every 10 s window of excited, measured lockstep runs, seed
    /// after seed: the MRE against the model's gain of `tune dd`'s methods (sysid, place,
    /// graybox), median over the seeds per window, and the worst window's.
    Dd(dd::DdBenchArgs),
    /// CPU use of `poise record` against a real-time poised, and the loss-free rates.
    Record {
        /// Recording length per rate [s].
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Loop rates to try [Hz].
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "100,500,1000,2000,5000,10000"
        )]
        rates: Vec<f64>,
    },
    /// shm -> `poise zenoh` -> remote Zenoh subscriber latency on loopback, per encoding,
    /// next to a direct shared-memory subscriber; starts its own daemon (runs `poise-zenoh
    /// bench`; its --help shows the options).
    #[command(disable_help_flag = true)]
    Zenoh {
        /// poise-zenoh bench's arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

/// Run one benchmark.
///
/// # Errors
/// Bad arguments, or a run that failed (its message says which).
pub fn run(t: &Target, json_out: bool, cmd: BenchCmd, mode: Mode) -> Result<(), CliError> {
    // A bridge's benchmark is its own binary's `bench`.
    let bridge_bench = |name: &str, args: Vec<std::ffi::OsString>| {
        let mut all = external::global_args(&t.instance, json_out);
        all.push("bench".into());
        all.extend(args);
        external::run(name, &all, mode)
    };
    match cmd {
        BenchCmd::Loop {
            seconds,
            rate,
            no_cyclictest,
        } => latency::run(json_out, seconds, rate, no_cyclictest)?,
        BenchCmd::Daemon {
            rounds,
            seconds,
            rate,
            fifo,
            set,
            attach,
            variants,
        } => daemon::run(
            json_out,
            &daemon::DaemonArgs {
                rounds,
                seconds,
                rate,
                fifo,
                set,
                attach,
                variants,
            },
        )?,
        BenchCmd::Swap {
            count,
            cli_count,
            attach,
            fifo,
            compare_cli,
        } => swap::run(
            t,
            json_out,
            swap::SwapArgs {
                count,
                cli_count: cli_count.unwrap_or(count),
                attach,
                fifo,
                compare_cli,
            },
        )
        .map_err(CliError::command)?,
        BenchCmd::Experiment { runs, seconds } => record::experiment(json_out, runs, seconds)?,
        BenchCmd::Record { seconds, rates } => record::record(json_out, seconds, &rates)?,
        BenchCmd::Serial { seconds, fifo } => serial::run(json_out, seconds, fifo)?,
        BenchCmd::Estimator {
            seed,
            seconds,
            pitch_offset_deg,
            noise_deg,
        } => estimator::run(json_out, seed, seconds, pitch_offset_deg, noise_deg)?,
        BenchCmd::Autotune(a) => autotune::run(json_out, a)?,
        BenchCmd::Dd(a) => dd::run(json_out, &a)?,
        BenchCmd::Zenoh { args } => bridge_bench("zenoh", args)?,
        BenchCmd::Foxglove { args } => bridge_bench("foxglove", args)?,
        BenchCmd::Ros2 { args } => bridge_bench("ros2", args)?,
        BenchCmd::Soak {
            seconds,
            sample_every,
            split_every,
            keep_files,
            history_len,
        } => soak::run(
            json_out,
            &soak::SoakArgs {
                seconds,
                sample_every,
                split_every,
                keep_files,
                history_len,
            },
        )
        .map_err(CliError::command)?,
    }
    Ok(())
}
