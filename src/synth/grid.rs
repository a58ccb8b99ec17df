//! The test grids a synthetic campaign covers: the thesis's Tables 4.1-4.5, or a small subset
//! that still touches every configuration, both waves, the encoder, a tracking error and a repeat.

use serde::{Deserialize, Serialize};

use crate::runname::{Config, RunName, Wave};

/// Which grid to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Tables 4.1-4.5 of the thesis: 269 takes, about 1 GB of text.
    Thesis,
    /// Nine short takes (a few MB): every configuration, sine and triangle, two encoder logs,
    /// one velocity-limited run and one repeat.
    Small,
}

/// One take to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TakeSpec {
    pub run: RunName,
    /// 1 for the first take, 2 for the repeat `... (2)`.
    pub take: u32,
    /// Number of cycles, or `None` for the campaign rule.
    pub cycles: Option<u32>,
}

impl TakeSpec {
    /// Unique id within the campaign, as the store names takes: the run id, plus `_take{n}`
    /// for repeats.
    pub fn take_id(&self) -> String {
        if self.take == 1 { self.run.id() } else { format!("{}_take{}", self.run.id(), self.take) }
    }

    /// File stem of the take's files: `CF-sin3-0.05`, or `CF-sin3-0.05 (2)` for a repeat.
    pub fn file_stem(&self) -> String {
        if self.take == 1 { self.run.id() } else { format!("{} ({})", self.run.id(), self.take) }
    }
}

fn run(config: Config, wave: Wave, amplitude_mm: f64, frequency_hz: f64) -> RunName {
    RunName { config, wave, amplitude_mm, frequency_hz }
}

/// The takes of a preset, in the order they were run (which decides the warm-up take).
pub fn takes(preset: Preset) -> Vec<TakeSpec> {
    let one = |r: RunName| TakeSpec { run: r, take: 1, cycles: None };
    match preset {
        Preset::Thesis => {
            let mut v: Vec<TakeSpec> = crate::runname::thesis_grid().into_iter().map(one).collect();
            // the first run of the day, repeated once the machine was warm (thesis Figure 4.10 a2)
            v.insert(1, TakeSpec { take: 2, ..v[0] });
            // "The frequency of the triangular excitations given to the encoder is only 0.5 Hz"
            // (4.3.2); the amplitude is not given: 10 mm as in Figure 4.15
            v.push(one(run(Config::Enco, Wave::Tri, 10.0, 0.5)));
            v
        }
        Preset::Small => {
            let with = |r: RunName, take: u32, cycles: u32| TakeSpec { run: r, take, cycles: Some(cycles) };
            vec![
                with(run(Config::CF, Wave::Sin, 10.0, 1.0), 1, 4),
                with(run(Config::CF, Wave::Sin, 10.0, 1.0), 2, 4),
                with(run(Config::CF, Wave::Sin, 15.0, 5.0), 1, 20),
                with(run(Config::VF, Wave::Sin, 15.0, 1.0), 1, 4),
                with(run(Config::VF, Wave::Tri, 15.0, 1.0), 1, 4),
                with(run(Config::VFMax, Wave::Sin, 15.0, 1.0), 1, 4),
                with(run(Config::VFMin, Wave::Sin, 15.0, 1.0), 1, 4),
                with(run(Config::Enco, Wave::Sin, 10.0, 1.0), 1, 4),
                with(run(Config::Enco, Wave::Tri, 10.0, 0.5), 1, 3),
            ]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_grid_matches_tables_4_1_to_4_5() {
        let t = takes(Preset::Thesis);
        let count =
            |c: Config, w: Wave| t.iter().filter(|s| s.run.config == c && s.run.wave == w && s.take == 1).count();
        assert_eq!(count(Config::CF, Wave::Sin), 40); // Table 4.1: 8 x 5
        assert_eq!(count(Config::VF, Wave::Sin), 55); // 4.2(a): 11 x 5
        assert_eq!(count(Config::VF, Wave::Tri), 22); // 4.2(b): 11 x 2
        assert_eq!(count(Config::VFMax, Wave::Sin), 55); // 4.3
        assert_eq!(count(Config::VFMin, Wave::Sin), 55); // 4.4
        assert_eq!(count(Config::Enco, Wave::Sin), 40); // 4.5
        assert_eq!(count(Config::Enco, Wave::Tri), 1);
        assert_eq!(t.len(), 269);
        assert_eq!(t[1].file_stem(), "CF-sin3-0.05 (2)");
        assert_eq!(t[1].take_id(), "CF-sin3-0.05_take2");
        let mut ids: Vec<String> = t.iter().map(|s| s.take_id()).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), t.len());
        assert!(t.iter().any(|s| s.run.id() == "VF-sin8-0.3"));
        assert!(t.iter().any(|s| s.run.id() == "Enco-sin8-1"));
    }
}
