//! Channel roles: which column is time, displacement, force, command or encoder angle, decided
//! from units first, names second, and the rig configuration's overrides by name above both.
//!
//! Also converts each column to SI in place (`values = raw * si_scale`).

use crate::rig::{EncoderAngleUnit, RigConfig};

use super::units::{self, Quantity, UnitInfo};
use super::{Channel, Role};

/// A column as read from a file, before roles and SI conversion.
#[derive(Debug, Clone, Default)]
pub(crate) struct RawChannel {
    pub name: String,
    pub unit: String,
    pub values: Vec<f64>,
}

/// Lower-case words of a channel name (split on anything that is not a letter or digit).
fn words(name: &str) -> Vec<String> {
    name.to_lowercase().split(|c: char| !c.is_alphanumeric()).filter(|w| !w.is_empty()).map(str::to_string).collect()
}

fn name_says(name: &str, substrings: &[&str], tokens: &[&str]) -> bool {
    let lower = name.to_lowercase();
    substrings.iter().any(|s| lower.contains(s)) || words(name).iter().any(|w| tokens.contains(&w.as_str()))
}

/// `Sollwert`, `Command`, `Set Point`, `Cmd`...
pub(crate) fn is_command_name(name: &str) -> bool {
    name_says(
        name,
        &["sollwert", "command", "setpoint", "set point", "set-point", "consigna", "commande", "comando"],
        &["soll", "cmd", "demand", "sp"],
    )
}

/// `Minute`, `Stunde`, `Segundo`...: a clock field, whose `m` is minutes, not metres.
fn is_clock_name(name: &str) -> bool {
    name_says(name, &[], &["hour", "hours", "minute", "minutes", "stunde", "minuten", "hora", "minuto", "minutos"])
}

pub(crate) fn is_time_name(name: &str) -> bool {
    name_says(name, &["zeit", "time", "tiempo", "temps", "tempo"], &["t"])
}

pub(crate) fn is_force_name(name: &str) -> bool {
    name_says(name, &["force", "kraft", "fuerza", "forza", "load", "carga"], &["last", "f"])
}

pub(crate) fn is_displacement_name(name: &str) -> bool {
    name_says(
        name,
        &[
            "displacement",
            "desplazamiento",
            "déplacement",
            "deplacement",
            "spostamento",
            "position",
            "stroke",
            "crosshead",
            "verschiebung",
            "traverse",
        ],
        &["disp", "pos", "weg", "hub", "lvdt", "s", "x"],
    )
}

pub(crate) fn is_encoder_name(name: &str) -> bool {
    name_says(name, &["encoder", "angle", "winkel", "ángulo", "angulo", "theta", "drehgeber"], &["enc", "phi"])
}

/// How an encoder angle without a unit (or in a headerless log) is to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AngleUnit {
    Counts,
    Degrees,
}

/// Decide counts or degrees for an angle column: the rig configuration if it says, else the values
/// (all integers => counts: a degree log of a 1024-count encoder steps by 0.3515625 deg, so it
/// holds fractions unless the shaft never leaves a multiple of 45 deg).
pub(crate) fn decide_angle_unit(values: &[f64], rig: &RigConfig, what: &str, notes: &mut Vec<String>) -> AngleUnit {
    match rig.encoder_angle_unit {
        EncoderAngleUnit::Counts => AngleUnit::Counts,
        EncoderAngleUnit::Degrees => AngleUnit::Degrees,
        EncoderAngleUnit::Auto => {
            let finite = values.iter().filter(|v| v.is_finite());
            let integral = finite.clone().all(|v| v.fract() == 0.0);
            let max_step = values.windows(2).map(|w| (w[1] - w[0]).abs()).filter(|d| d.is_finite()).fold(0.0, f64::max);
            if integral {
                notes.push(format!(
                    "{what}: angle unit decided from the values: all integers (largest step {max_step} between samples) => \
                     encoder counts (set encoder_angle_unit in the rig file to override)"
                ));
                AngleUnit::Counts
            } else {
                notes.push(format!(
                    "{what}: angle unit decided from the values: fractional values => degrees \
                     (set encoder_angle_unit in the rig file to override)"
                ));
                AngleUnit::Degrees
            }
        }
    }
}

/// [`assign_with`] without the LabVIEW rule.
#[cfg(test)]
pub(crate) fn assign(
    raw: Vec<RawChannel>,
    rig: &RigConfig,
    warnings: &mut Vec<String>,
    notes: &mut Vec<String>,
) -> Vec<Channel> {
    assign_with(raw, rig, warnings, notes, false)
}

/// Assign roles and convert to SI. Only one channel each gets Time, Displacement, Force and
/// EncoderAngle; several may be Command. `warnings`/`notes` receive what was decided and why.
/// With `sole_channel_angle` (a LabVIEW file), a file whose only data channel has neither a unit
/// nor a telling name (`Untitled`, a DAQmx `Dev1/ctr0`) is the encoder log it was written for:
/// that channel is the angle.
pub(crate) fn assign_with(
    raw: Vec<RawChannel>,
    rig: &RigConfig,
    warnings: &mut Vec<String>,
    notes: &mut Vec<String>,
    sole_channel_angle: bool,
) -> Vec<Channel> {
    let info: Vec<UnitInfo> = raw.iter().map(|c| units::lookup(&c.unit)).collect();
    let mut roles: Vec<Option<Role>> = vec![None; raw.len()];

    // 1. explicit overrides by name win over everything
    let o = &rig.channels;
    let overrides = [
        (Role::Time, &o.time),
        (Role::Displacement, &o.displacement),
        (Role::Force, &o.force),
        (Role::Command, &o.command),
        (Role::EncoderAngle, &o.encoder),
    ];
    let mut overridden = Vec::new();
    for (role, name) in overrides {
        let Some(name) = name.as_deref().map(str::trim) else { continue };
        let found = raw.iter().position(|c| c.name.trim() == name || units::split_name_unit(&c.name).0 == name);
        if let Some(i) = found {
            if let Some(prev) = roles[i] {
                warnings.push(format!(
                    "rig configuration names channel `{name}` for both {} and {}; keeping {}",
                    role_word(prev),
                    role_word(role),
                    role_word(prev)
                ));
                continue;
            }
            roles[i] = Some(role);
            overridden.push(role);
            notes.push(format!("channel `{}`: {} by the rig configuration", raw[i].name, role_word(role)));
        }
    }
    let free = |roles: &[Option<Role>], i: usize| roles[i].is_none();

    // 2. command / set-point channels by name (a `Sollwert` in kN is a command, not the force)
    if !overridden.contains(&Role::Command) {
        for i in 0..raw.len() {
            if free(&roles, i)
                && is_command_name(&raw[i].name)
                && matches!(info[i].quantity, Quantity::Length | Quantity::Force)
            {
                roles[i] = Some(Role::Command);
            }
        }
    }

    // 3. unique roles: units first (preferring a telling name among several), names second
    type RoleRule = (Role, &'static [Quantity], fn(&str) -> bool);
    let unique: [RoleRule; 4] = [
        (Role::Time, &[Quantity::Time], is_time_name),
        (Role::Force, &[Quantity::Force], is_force_name),
        (Role::Displacement, &[Quantity::Length], is_displacement_name),
        (Role::EncoderAngle, &[Quantity::Angle, Quantity::EncoderCounts], is_encoder_name),
    ];
    for (role, quantities, says) in unique {
        if overridden.contains(&role) {
            continue;
        }
        // (a LabVIEW clock channel `Minute [m]` is not a length)
        let by_unit: Vec<usize> = (0..raw.len())
            .filter(|&i| free(&roles, i) && quantities.contains(&info[i].quantity))
            .filter(|&i| !(role == Role::Displacement && is_clock_name(&raw[i].name)))
            .collect();
        let pick = by_unit.iter().copied().find(|&i| says(&raw[i].name)).or(by_unit.first().copied());
        let pick = pick.or_else(|| {
            // names second: a telling name without any unit
            (0..raw.len()).find(|&i| {
                free(&roles, i)
                    && info[i].quantity == Quantity::None
                    && says(&raw[i].name)
                    && !(role != Role::Time && is_time_name(&raw[i].name))
            })
        });
        if let Some(i) = pick {
            roles[i] = Some(role);
        }
    }

    // 3b. the only data channel of a LabVIEW log, unnamed and without a unit
    let measured = |r: &Option<Role>| matches!(r, Some(Role::EncoderAngle | Role::Force | Role::Displacement));
    if sole_channel_angle && !overridden.contains(&Role::EncoderAngle) && !roles.iter().any(measured) {
        let data: Vec<usize> = (0..raw.len()).filter(|&i| roles[i].is_none()).collect();
        if let [i] = data[..]
            && info[i].quantity == Quantity::None
        {
            roles[i] = Some(Role::EncoderAngle);
            notes.push(format!(
                "channel `{}`: the file's only data channel, without a unit or a telling name: taken as the encoder angle",
                raw[i].name
            ));
        }
    }

    // 4. SI conversion
    let mut out = Vec::with_capacity(raw.len());
    for (i, mut c) in raw.into_iter().enumerate() {
        let role = roles[i].unwrap_or(Role::Other);
        let ui = info[i];
        let name = c.name.clone();
        let (si_scale, si_unit): (f64, String) = match role {
            Role::Time => expect_quantity(&c, ui, &[Quantity::Time], "s", "time", warnings),
            Role::Displacement => expect_quantity(&c, ui, &[Quantity::Length], "m", "displacement", warnings),
            Role::Force => expect_quantity(&c, ui, &[Quantity::Force], "N", "force", warnings),
            Role::Command => {
                let si = if ui.quantity == Quantity::Force { "N" } else { "m" };
                expect_quantity(&c, ui, &[Quantity::Length, Quantity::Force], si, "command", warnings)
            }
            Role::EncoderAngle => match ui.quantity {
                Quantity::Angle => (ui.si_scale, "rad".into()),
                Quantity::EncoderCounts => (counts_to_rad(rig), "rad".into()),
                Quantity::None => match decide_angle_unit(&c.values, rig, &format!("channel `{name}`"), notes) {
                    AngleUnit::Counts => (counts_to_rad(rig), "rad".into()),
                    AngleUnit::Degrees => (std::f64::consts::PI / 180.0, "rad".into()),
                },
                _ => {
                    warnings.push(format!(
                        "channel `{name}` is the encoder angle but its unit `{}` is not an angle; values kept unscaled",
                        c.unit
                    ));
                    (1.0, c.unit.clone())
                }
            },
            Role::Other => match ui.quantity {
                Quantity::Time | Quantity::Length | Quantity::Force | Quantity::Angle => {
                    (ui.si_scale, ui.si_unit.to_string())
                }
                Quantity::Unknown => {
                    warnings
                        .push(format!("channel `{name}`: unit `{}` not recognised; kept as other, unscaled", c.unit));
                    (1.0, c.unit.clone())
                }
                _ => (1.0, c.unit.clone()),
            },
        };
        if si_scale != 1.0 {
            for v in c.values.iter_mut() {
                *v *= si_scale;
            }
        }
        out.push(Channel { name: c.name, unit: c.unit, role, si_unit, si_scale, values: c.values });
    }
    out
}

fn counts_to_rad(rig: &RigConfig) -> f64 {
    std::f64::consts::TAU / rig.constants.encoder_counts_per_rev
}

fn expect_quantity(
    c: &RawChannel,
    ui: UnitInfo,
    allowed: &[Quantity],
    si: &str,
    what: &str,
    warnings: &mut Vec<String>,
) -> (f64, String) {
    if allowed.contains(&ui.quantity) {
        (ui.si_scale, ui.si_unit.to_string())
    } else if ui.quantity == Quantity::None {
        warnings.push(format!("channel `{}` is the {what} by its name but has no unit; values taken as {si}", c.name));
        (1.0, si.to_string())
    } else {
        warnings.push(format!(
            "channel `{}` is the {what} but its unit `{}` is not a {what} unit; values kept unscaled",
            c.name, c.unit
        ));
        (1.0, c.unit.clone())
    }
}

pub(crate) fn role_word(r: Role) -> &'static str {
    match r {
        Role::Time => "time",
        Role::Displacement => "displacement",
        Role::Force => "force",
        Role::Command => "command",
        Role::EncoderAngle => "encoder angle",
        Role::Other => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::ChannelOverrides;

    fn raw(name: &str, unit: &str) -> RawChannel {
        RawChannel { name: name.into(), unit: unit.into(), values: vec![1.0, 2.0] }
    }

    fn roles_of(chs: &[Channel]) -> Vec<Role> {
        chs.iter().map(|c| c.role).collect()
    }

    #[test]
    fn german_block_roles() {
        let (mut w, mut n) = (vec![], vec![]);
        let chs = assign(
            vec![
                raw("Datum", "d"),
                raw("Laufzeit", "s"),
                raw("Ch 1 Kraft Sollwert", "kN"),
                raw("Ch 1 Kraft", "kN"),
                raw("Ch 1 Weg", "mm"),
                raw("1944 B", "mm"),
                raw("1281068", "mm"),
                raw("2157", "mm"),
            ],
            &RigConfig::default(),
            &mut w,
            &mut n,
        );
        use Role::*;
        assert_eq!(roles_of(&chs), vec![Other, Time, Command, Force, Displacement, Other, Other, Other]);
        assert_eq!(chs[2].values, vec![1000.0, 2000.0]);
        assert_eq!(chs[2].si_unit, "N");
        assert_eq!(chs[5].si_unit, "m");
        assert_eq!(chs[0].si_unit, "d");
        assert!(w.is_empty(), "{w:?}");
    }

    #[test]
    fn first_length_channel_wins_without_a_telling_name() {
        let (mut w, mut n) = (vec![], vec![]);
        let chs =
            assign(vec![raw("A", "mm"), raw("B", "mm"), raw("Load", "lbf")], &RigConfig::default(), &mut w, &mut n);
        assert_eq!(roles_of(&chs), vec![Role::Displacement, Role::Other, Role::Force]);
        assert_eq!(chs[2].values[0], 4.4482216152605);
    }

    #[test]
    fn names_second_and_overrides_first() {
        let (mut w, mut n) = (vec![], vec![]);
        let chs = assign(
            vec![raw("Time", ""), raw("Axial Force", ""), raw("V1", "V")],
            &RigConfig::default(),
            &mut w,
            &mut n,
        );
        assert_eq!(roles_of(&chs), vec![Role::Time, Role::Force, Role::Other]);
        assert_eq!(w.len(), 2, "{w:?}");
        let rig = RigConfig {
            channels: ChannelOverrides {
                force: Some("V1".into()),
                displacement: Some("Axial Force".into()),
                ..Default::default()
            },
            ..Default::default()
        };
        let (mut w, mut n) = (vec![], vec![]);
        let chs = assign(vec![raw("Time", "s"), raw("Axial Force", "kN"), raw("V1 ", "V")], &rig, &mut w, &mut n);
        assert_eq!(roles_of(&chs), vec![Role::Time, Role::Displacement, Role::Force]);
        assert!(w.iter().any(|m| m.contains("not a force unit")), "{w:?}");
    }

    #[test]
    fn a_clock_channel_in_minutes_is_no_displacement() {
        // a LabVIEW log's time-of-day fields beside its data
        let (mut w, mut n) = (Vec::new(), Vec::new());
        let chs = assign(
            vec![raw("X_Value", "s"), raw("Voltage", "V"), raw("Hour", "h"), raw("Minute", "m")],
            &RigConfig::default(),
            &mut w,
            &mut n,
        );
        assert_eq!(roles_of(&chs), vec![Role::Time, Role::Other, Role::Other, Role::Other]);
        let chs = assign(vec![raw("Time", "s"), raw("Stroke", "m")], &RigConfig::default(), &mut w, &mut n);
        assert_eq!(roles_of(&chs), vec![Role::Time, Role::Displacement]);
    }

    #[test]
    fn encoder_channels() {
        let (mut w, mut n) = (vec![], vec![]);
        let chs = assign(vec![raw("X_Value", "s"), raw("Encoder", "counts")], &RigConfig::default(), &mut w, &mut n);
        assert_eq!(roles_of(&chs), vec![Role::Time, Role::EncoderAngle]);
        assert_eq!(chs[1].values[1], 2.0 * std::f64::consts::TAU / 1024.0);
        let (mut w, mut n) = (vec![], vec![]);
        let mut c = raw("Winkel", "");
        c.values = vec![0.0, 0.3515625, 0.703125];
        let chs = assign(vec![c], &RigConfig::default(), &mut w, &mut n);
        assert_eq!(chs[0].role, Role::EncoderAngle);
        assert_eq!(chs[0].values[2], 0.703125_f64 * std::f64::consts::PI / 180.0);
        assert!(n.iter().any(|m| m.contains("degrees")));
        // a controller count (segments) is not an encoder
        let chs = assign(vec![raw("Axial Count", "segments")], &RigConfig::default(), &mut w, &mut n);
        assert_eq!(chs[0].role, Role::Other);
    }
}
