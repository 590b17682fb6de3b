//! `bkd models`: the TCP model-zoo presets (`models/*.toml`,
//! docs/models.md) with parameter counts taken from built models.
//! Also home of [`PresetArg`], the clap `ValueEnum` wrapper of
//! [`bkd_tcp::Preset`] other subcommands use.

use anyhow::Result;
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{Preset, parameter_count};
use clap::builder::PossibleValue;
use std::io::Write;
use tch::Device;

/// A [`Preset`] as a command-line value (`tcp-26.6m`, `tcp-16.6m`,
/// `tcp-10.3m`, `tcp-5.4m`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PresetArg(pub Preset);

impl clap::ValueEnum for PresetArg {
    fn value_variants<'a>() -> &'a [Self] {
        &[
            PresetArg(Preset::Tcp26m),
            PresetArg(Preset::Tcp16m),
            PresetArg(Preset::Tcp10m),
            PresetArg(Preset::Tcp5m),
        ]
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.name()).help(self.0.backbone()))
    }
}

/// Arguments of `bkd models`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print one JSON object per preset instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Builds each preset on the CPU (no forward pass) and prints its name,
/// backbone, exact parameter count and fp32 checkpoint size.
pub fn run(a: Args) -> Result<()> {
    let mut out = std::io::stdout().lock();
    if !a.json {
        writeln!(
            out,
            "{:<10}  {:<26}  {:>12}  {:>9}  {:>9}",
            "preset", "backbone", "parameters", "vs name", "fp32 MB"
        )?;
    }
    for p in Preset::ALL {
        let m = TcpModel::new(&p.config(), Device::Cpu)?;
        let n = parameter_count(&m.vs);
        // Every tensor of the checkpoint (parameters and BatchNorm buffers), 4 bytes each.
        let numel: i64 = m.vs.variables().values().map(|t| t.numel() as i64).sum();
        let mb = numel as f64 * 4.0 / 1e6;
        let off = 100.0 * (n - p.nominal_parameters()) as f64 / p.nominal_parameters() as f64;
        if a.json {
            let v = serde_json::json!({
                "preset": p.name(), "backbone": p.backbone(), "parameters": n,
                "fp32_mb": mb, "vs_nominal_percent": off,
            });
            writeln!(out, "{v}")?;
        } else {
            writeln!(
                out,
                "{:<10}  {:<26}  {:>12}  {:>+8.2}%  {:>9.1}",
                p.name(),
                p.backbone(),
                n,
                off,
                mb
            )?;
        }
    }
    Ok(())
}
