//! The physical parameter set: one table drives the struct, validation, names and TOML form.

use serde::Serialize;

use crate::error::{HopperError, Result, Shown};

/// How the hose's resistance to the flow is computed (paper eq 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum HoseRegime {
    /// R_t = 32 mu / D^2.
    Laminar,
    /// R_t = 0.158 mu Re^(3/4) / D^2, with Re of the nominal choked supply flow,
    /// solved self-consistently once per parameter set.
    Turbulent,
}

/// What the valve does during the off part of a PWM period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PwmOffState {
    /// A 3/2 valve de-energised: the chamber is connected to the exhaust.
    Exhaust,
    /// Both ports sealed (a 3/3 valve, or a second valve).
    Closed,
}

/// A parameter value as seen from outside: a number or the name of a choice.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Float(f64),
    Choice(&'static str),
}

/// A new value given to [`Params::with_changes`]: a number, or a choice by its name
/// (`2.0.into()`, `"closed".into()`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Change<'a> {
    Number(f64),
    Choice(&'a str),
}

impl From<f64> for Change<'_> {
    fn from(value: f64) -> Self {
        Change::Number(value)
    }
}

impl<'a> From<&'a str> for Change<'a> {
    fn from(name: &'a str) -> Self {
        Change::Choice(name)
    }
}

/// Description of one numeric parameter: its name, unit, paper symbol and physical range.
#[derive(Debug, Clone, Copy)]
pub struct FieldSpec {
    pub name: &'static str,
    pub unit: &'static str,
    pub paper_symbol: &'static str,
    pub doc: &'static str,
    pub min: f64,
    pub max: f64,
    pub min_inclusive: bool,
    pub max_inclusive: bool,
    get: fn(&Params) -> f64,
    set: fn(&mut Params, f64),
}

impl FieldSpec {
    /// Checks a value against this field's finite physical range.
    pub fn check(&self, value: f64) -> Result<()> {
        if !value.is_finite() {
            return Err(HopperError::invalid(
                self.name,
                format!("must be finite, got {}", Shown(value)),
            ));
        }
        let below = if self.min_inclusive {
            value < self.min
        } else {
            value <= self.min
        };
        let above = if self.max_inclusive {
            value > self.max
        } else {
            value >= self.max
        };
        if below || above {
            // A dimensionless field ("-") shows no unit.
            let unit = if self.unit == "-" {
                String::new()
            } else {
                format!(" {}", self.unit)
            };
            let lo = if self.min_inclusive { '[' } else { '(' };
            let hi = if self.max_inclusive { ']' } else { ')' };
            return Err(HopperError::invalid(
                self.name,
                format!(
                    "{}{unit} is outside its physical range {lo}{}, {}{hi}",
                    Shown(value),
                    Shown(self.min),
                    Shown(self.max)
                ),
            ));
        }
        Ok(())
    }

    /// Reads this field from a parameter set.
    pub fn get(&self, params: &Params) -> f64 {
        (self.get)(params)
    }
}

/// The pairs of fields `Params::validate` relates: (the field its error names, the other one).
const RELATIONS: [(&str, &str); 10] = [
    ("polytropic_chamber", "heat_capacity_ratio"),
    ("polytropic_inflow", "heat_capacity_ratio"),
    ("polytropic_exhaust", "heat_capacity_ratio"),
    ("dynamic_friction_n", "static_friction_n"),
    ("supply_pressure_pa", "atmospheric_pressure_pa"),
    ("flow_linearisation_ratio", "heat_capacity_ratio"),
    ("control_stroke_min_m", "control_stroke_max_m"),
    ("control_stroke_max_m", "stroke_m"),
    ("pressurise_stroke_m", "stroke_m"),
    ("duty_cycle_min", "duty_cycle_max"),
];

/// A broken relation is named after the field the caller changed: `replace(stroke_m=0.1)`
/// that leaves `control_stroke_max_m = 0.145` above it names `stroke_m`, not the field left alone.
fn blame_a_change(error: HopperError, changed_fields: &[&str]) -> HopperError {
    let changed = |field: &str| changed_fields.contains(&field);
    match error {
        HopperError::InvalidParameter { name, reason } if !changed(&name) => {
            let partner = RELATIONS
                .iter()
                .find(|(named, other)| *named == name && changed(other))
                .map(|(_, other)| *other);
            match partner {
                Some(other) => HopperError::InvalidParameter {
                    name: other.to_string(),
                    reason: format!("{name} = {reason}"),
                },
                None => HopperError::InvalidParameter { name, reason },
            }
        }
        other => other,
    }
}

/// The stiffest contact (ground or end stop, N/m) a parameter set may have. At 1e10 N/m the
/// robot rests 2e-9 m deep in the ground, well above the event location's resolution; at 1e11
/// and beyond the depths approach its 1e-12 m guard offset and the explicit method's apexes
/// came out wrong (0.03 m for 0.14 m), so the range stops here.
pub const MAX_CONTACT_STIFFNESS: f64 = 1e10;

/// The most damping (N s/m) of a contact or of the viscous friction: 5 times critical for the
/// stiffest contact on a 1 kg leg; beyond it the solver's work grows without bound (1e100 let
/// the foot sink through the ground at 1 m/s).
pub const MAX_DAMPING: f64 = 1e6;

/// The highest flow linearisation ratio: closer to 1, the linear stretch of the orifice law is
/// too short for the solver (at 1 - 1e-16 the state became non-finite).
pub const MAX_LINEARISATION_RATIO: f64 = 1.0 - 1e-9;

/// The fastest PWM (Hz), far above any pneumatic on/off valve (a few hundred Hz): at 1e5 Hz a
/// robot that stopped on the ground kept firing edges until its hop ran out of steps, instead
/// of being reported stalled.
pub const MAX_PWM_FREQUENCY_HZ: f64 = 1e4;

macro_rules! float_params {
    ($( $name:ident : $unit:literal, $sym:literal, ($lo:expr, $lo_inc:expr), ($hi:expr, $hi_inc:expr), $doc:literal; )*) => {
        /// The complete physical parameter set of the robot. Build it from a preset
        /// ([`Params::preset`]) or a TOML file ([`Params::from_toml_str`]), change it with
        /// [`Params::set`], and check it with [`Params::validate`] before use. It serializes
        /// (serde) with the field names of the TOML form, which [`Params::from_toml_str`] reads.
        #[derive(Debug, Clone, PartialEq, Serialize)]
        pub struct Params {
            $( #[doc = $doc] pub $name: f64, )*
            /// How the hose resistance is computed.
            pub hose_flow_regime: HoseRegime,
            /// Valve state during the off part of a PWM period.
            pub pwm_off_state: PwmOffState,
        }

        /// Every numeric parameter, in file order.
        pub static FIELDS: &[FieldSpec] = &[
            $( FieldSpec {
                name: stringify!($name),
                unit: $unit,
                paper_symbol: $sym,
                doc: $doc,
                min: $lo,
                max: $hi,
                min_inclusive: $lo_inc,
                max_inclusive: $hi_inc,
                get: |p| p.$name,
                set: |p, v| p.$name = v,
            }, )*
        ];

        impl Params {
            fn zeroed() -> Self {
                Params {
                    $( $name: f64::NAN, )*
                    hose_flow_regime: HoseRegime::Laminar,
                    pwm_off_state: PwmOffState::Exhaust,
                }
            }
        }
    };
}

float_params! {
    leg_mass_kg: "kg", "M_1", (0.0, false), (1e6, true), "Mass of the leg (piston and rod).";
    body_mass_kg: "kg", "M_2", (0.0, false), (1e6, true), "Mass of the body (cylinder, carriage).";
    gravity_m_s2: "m/s^2", "g", (0.0, false), (1e3, true), "Gravitational acceleration.";
    stroke_m: "m", "L_b - h", (0.0, false), (5.0, true), "Usable stroke between the end stops.";
    body_cog_offset_m: "m", "C", (0.0, true), (10.0, true), "Height of the body's centre of mass above the foot at zero stroke.";
    stop_stiffness_n_m: "N/m", "K_x", (0.0, false), (MAX_CONTACT_STIFFNESS, true), "Stiffness of the end stops (both ends).";
    stop_damping_n_s_m: "N s/m", "C_x", (0.0, true), (MAX_DAMPING, true), "Damping of the end stops.";
    ground_stiffness_n_m: "N/m", "K_G", (0.0, false), (MAX_CONTACT_STIFFNESS, true), "Stiffness of the foot-ground contact.";
    ground_damping_n_s_m: "N s/m", "B_G", (0.0, true), (MAX_DAMPING, true), "Damping of the foot-ground contact.";
    static_friction_n: "N", "F_sf", (0.0, true), (1e6, true), "Static (break-away) dry friction between leg and body.";
    dynamic_friction_n: "N", "F_df", (0.0, true), (1e6, true), "Sliding dry friction between leg and body.";
    viscous_friction_n_s_m: "N s/m", "beta", (0.0, true), (MAX_DAMPING, true), "Viscous friction between leg and body.";
    piston_area_m2: "m^2", "A", (0.0, false), (10.0, true), "Piston (bore) area of the cylinder.";
    dead_volume_m3: "m^3", "-", (0.0, false), (10.0, true), "Chamber volume at zero stroke (ports, hose, valve body).";
    supply_pressure_pa: "Pa", "P_s", (0.0, false), (1e8, true), "Absolute supply pressure.";
    atmospheric_pressure_pa: "Pa", "P_a", (1e3, true), (1e7, true), "Absolute atmospheric pressure.";
    discharge_coefficient: "-", "C_f", (0.0, false), (1.0, true), "Valve discharge coefficient.";
    valve_port_area_m2: "m^2", "A_v", (0.0, true), (1.0, true), "Valve orifice area.";
    hose_length_m: "m", "L_t", (0.0, true), (1e3, true), "Length of the hose between valve and cylinder.";
    hose_diameter_m: "m", "D", (0.0, false), (1.0, true), "Inner diameter of the hose.";
    air_viscosity_pa_s: "Pa s", "mu", (0.0, false), (1.0, true), "Dynamic viscosity of air.";
    air_temperature_k: "K", "T", (0.0, false), (1e4, true), "Air temperature (supply and chamber).";
    gas_constant_j_kg_k: "J/(kg K)", "R", (0.0, false), (1e5, true), "Specific gas constant of air.";
    heat_capacity_ratio: "-", "k", (1.0, false), (2.0, true), "Ratio of specific heats of air.";
    speed_of_sound_m_s: "m/s", "C", (0.0, false), (1e4, true), "Speed of sound in the hose.";
    polytropic_chamber: "-", "alpha", (1.0, true), (2.0, true), "Polytropic factor of the air in the chamber, in [1, k].";
    polytropic_inflow: "-", "alpha_in", (1.0, true), (2.0, true), "Polytropic factor of the inflow, in [1, k].";
    polytropic_exhaust: "-", "alpha_ex", (1.0, true), (2.0, true), "Polytropic factor of the outflow, in [1, k].";
    flow_linearisation_ratio: "-", "-", (0.0, false), (MAX_LINEARISATION_RATIO, true), "Pressure ratio above which the orifice law is linearised to zero flow at ratio 1.";
    valve_delay_s: "s", "-", (0.0, true), (1.0, true), "Actuation delay of the valve (command to flow).";
    pwm_frequency_hz: "Hz", "-", (0.0, false), (MAX_PWM_FREQUENCY_HZ, true), "PWM frequency while pressurising.";
    duty_cycle: "-", "dc", (0.0, true), (1.0, true), "PWM duty cycle while pressurising, when the control is the stroke.";
    pressurise_stroke_m: "m", "x", (0.0, true), (5.0, true), "Stroke at which pressurisation starts under stroke timing when the control is the duty cycle.";
    control_stroke_min_m: "m", "x_min", (0.0, true), (5.0, true), "Lower limit of the commanded pressurisation stroke (eq 19).";
    control_stroke_max_m: "m", "x_max", (0.0, true), (5.0, true), "Upper limit of the commanded pressurisation stroke (eq 19).";
    duty_cycle_min: "-", "dc_min", (0.0, true), (1.0, true), "Lower limit of the commanded duty cycle (eq 16).";
    duty_cycle_max: "-", "dc_max", (0.0, true), (1.0, true), "Upper limit of the commanded duty cycle (eq 16).";
}

const PRESETS: &[(&str, &str)] = &[
    ("default", include_str!("../presets/default.toml")),
    ("paper", include_str!("../presets/paper.toml")),
];

/// Names of the parameter sets shipped with the library.
pub fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(name, _)| *name).collect()
}

/// The TOML text of a shipped preset.
pub fn preset_toml(name: &str) -> Result<&'static str> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| {
            HopperError::invalid(
                "preset",
                format!("unknown preset {name:?}; known: {:?}", preset_names()),
            )
        })
}

/// Looks up the description of a numeric parameter by name.
pub fn field(name: &str) -> Option<&'static FieldSpec> {
    FIELDS.iter().find(|f| f.name == name)
}

/// Names of every parameter (numeric ones, then the choices), in file order.
pub fn names() -> Vec<&'static str> {
    let mut all: Vec<&'static str> = FIELDS.iter().map(|f| f.name).collect();
    all.extend(["hose_flow_regime", "pwm_off_state"]);
    all
}

impl Default for Params {
    fn default() -> Self {
        Params::preset("default").expect("the shipped default preset is valid")
    }
}

impl Params {
    /// A shipped parameter set: `default` (calibrated) or `paper` (Table 1, minimally fixed).
    pub fn preset(name: &str) -> Result<Self> {
        Params::from_toml_str(preset_toml(name)?)
    }

    /// Parses a TOML parameter file. A file may name `base = "preset"` and give only the
    /// fields that differ; without `base`, missing fields come from `default`. Unknown
    /// fields are an error.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let at = e.span().map(|span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.rsplit('\n').next().unwrap_or("").chars().count() + 1;
                let content: String = text
                    .lines()
                    .nth(line - 1)
                    .unwrap_or("")
                    .chars()
                    .take(60)
                    .collect();
                format!(" at line {line}, column {column}: `{}`", content.trim_end())
            });
            HopperError::invalid(
                "toml",
                format!("{}{}", e.message().trim_end(), at.unwrap_or_default()),
            )
        })?;
        let base = match table.get("base") {
            None => None,
            Some(toml::Value::String(name)) => Some(name.as_str()),
            Some(other) => {
                return Err(HopperError::invalid(
                    "base",
                    format!("must be a preset name, got {other}"),
                ))
            }
        };
        let mut params = match base {
            Some(name) => Params::preset(name)?,
            None if table.len() >= names().len() => Params::zeroed(),
            None => Params::default(),
        };
        for (key, value) in &table {
            if key == "base" {
                continue;
            }
            let value = match value {
                toml::Value::Float(v) => ParamValue::Float(*v),
                toml::Value::Integer(v) => ParamValue::Float(*v as f64),
                toml::Value::String(s) => ParamValue::Choice(choice_name(key, s)?),
                other => {
                    return Err(HopperError::invalid(
                        key,
                        format!("unsupported TOML value {other}"),
                    ))
                }
            };
            params.set_unchecked(key, value)?;
        }
        // A file of changes to a preset is blamed as `with_changes` is: by the fields it gives.
        let given: Vec<&str> = table
            .keys()
            .map(String::as_str)
            .filter(|k| *k != "base")
            .collect();
        params.validate().map_err(|e| blame_a_change(e, &given))?;
        Ok(params)
    }

    /// Sets one parameter by name and validates the whole set; on error `self` is unchanged.
    pub fn set(&mut self, name: &str, value: ParamValue) -> Result<()> {
        let mut changed = self.clone();
        changed.set_unchecked(name, value)?;
        changed.validate().map_err(|e| blame_a_change(e, &[name]))?;
        *self = changed;
        Ok(())
    }

    fn set_unchecked(&mut self, name: &str, value: ParamValue) -> Result<()> {
        match (name, value) {
            ("hose_flow_regime", ParamValue::Choice(c)) => {
                self.hose_flow_regime = match choice_name(name, c)? {
                    "laminar" => HoseRegime::Laminar,
                    _ => HoseRegime::Turbulent,
                }
            }
            ("pwm_off_state", ParamValue::Choice(c)) => {
                self.pwm_off_state = match choice_name(name, c)? {
                    "exhaust" => PwmOffState::Exhaust,
                    _ => PwmOffState::Closed,
                }
            }
            (_, ParamValue::Float(v)) => match field(name) {
                Some(spec) => (spec.set)(self, v),
                None if names().contains(&name) => {
                    return Err(HopperError::invalid(name, "expects one of its named choices"))
                }
                None => return Err(unknown(name)),
            },
            (_, ParamValue::Choice(_)) => {
                return Err(if field(name).is_some() {
                    HopperError::invalid(name, "expects a number")
                } else {
                    unknown(name)
                })
            }
        }
        Ok(())
    }

    /// Sets a choice-valued parameter (`hose_flow_regime`, `pwm_off_state`) from its name.
    pub fn set_choice(&mut self, name: &str, value: &str) -> Result<()> {
        let choice = choice_name(name, value)?;
        self.set(name, ParamValue::Choice(choice))
    }

    /// A copy with several fields changed at once, validated once at the end (so that related
    /// fields can change together).
    pub fn with_changes(&self, changes: &[(&str, Change<'_>)]) -> Result<Params> {
        let mut changed = self.clone();
        for (name, value) in changes {
            let value = match *value {
                Change::Number(v) => ParamValue::Float(v),
                Change::Choice(text) => ParamValue::Choice(choice_name(name, text)?),
            };
            changed.set_unchecked(name, value)?;
        }
        let names: Vec<&str> = changes.iter().map(|(name, _)| *name).collect();
        changed.validate().map_err(|e| blame_a_change(e, &names))?;
        Ok(changed)
    }

    /// Reads one parameter by name.
    pub fn get(&self, name: &str) -> Result<ParamValue> {
        match name {
            "hose_flow_regime" => Ok(ParamValue::Choice(match self.hose_flow_regime {
                HoseRegime::Laminar => "laminar",
                HoseRegime::Turbulent => "turbulent",
            })),
            "pwm_off_state" => Ok(ParamValue::Choice(match self.pwm_off_state {
                PwmOffState::Exhaust => "exhaust",
                PwmOffState::Closed => "closed",
            })),
            _ => field(name)
                .map(|f| ParamValue::Float(f.get(self)))
                .ok_or_else(|| unknown(name)),
        }
    }

    /// Every parameter as (name, value), in file order.
    pub fn values(&self) -> Vec<(&'static str, ParamValue)> {
        names()
            .into_iter()
            .map(|n| (n, self.get(n).expect("known name")))
            .collect()
    }

    /// Checks every field's range and the relations between fields (`RELATIONS`); the error
    /// names the field.
    pub fn validate(&self) -> Result<()> {
        for spec in FIELDS {
            spec.check(spec.get(self))?;
        }
        let k = self.heat_capacity_ratio;
        for (name, value) in [
            ("polytropic_chamber", self.polytropic_chamber),
            ("polytropic_inflow", self.polytropic_inflow),
            ("polytropic_exhaust", self.polytropic_exhaust),
        ] {
            if value > k {
                return Err(HopperError::invalid(
                    name,
                    format!(
                        "{} exceeds the heat capacity ratio k = {}; a polytropic factor lies in [1, k]",
                        Shown(value),
                        Shown(k)
                    ),
                ));
            }
        }
        if self.dynamic_friction_n > self.static_friction_n {
            return Err(HopperError::invalid(
                "dynamic_friction_n",
                format!(
                    "{} N exceeds static_friction_n = {} N; static friction is at least the sliding level",
                    Shown(self.dynamic_friction_n),
                    Shown(self.static_friction_n)
                ),
            ));
        }
        if self.supply_pressure_pa <= self.atmospheric_pressure_pa {
            return Err(HopperError::invalid(
                "supply_pressure_pa",
                format!(
                    "{} Pa must exceed atmospheric_pressure_pa = {} Pa (both absolute)",
                    Shown(self.supply_pressure_pa),
                    Shown(self.atmospheric_pressure_pa)
                ),
            ));
        }
        let critical = crate::model::flow::critical_ratio(k);
        if self.flow_linearisation_ratio <= critical {
            return Err(HopperError::invalid(
                "flow_linearisation_ratio",
                format!(
                    "{} must lie above the critical pressure ratio {critical:.4}",
                    Shown(self.flow_linearisation_ratio)
                ),
            ));
        }
        if self.control_stroke_min_m > self.control_stroke_max_m {
            return Err(HopperError::invalid(
                "control_stroke_min_m",
                format!(
                    "{} m exceeds control_stroke_max_m = {} m",
                    Shown(self.control_stroke_min_m),
                    Shown(self.control_stroke_max_m)
                ),
            ));
        }
        if self.control_stroke_max_m > self.stroke_m {
            return Err(HopperError::invalid(
                "control_stroke_max_m",
                format!(
                    "{} m exceeds stroke_m = {} m",
                    Shown(self.control_stroke_max_m),
                    Shown(self.stroke_m)
                ),
            ));
        }
        if self.pressurise_stroke_m > self.stroke_m {
            return Err(HopperError::invalid(
                "pressurise_stroke_m",
                format!(
                    "{} m exceeds stroke_m = {} m",
                    Shown(self.pressurise_stroke_m),
                    Shown(self.stroke_m)
                ),
            ));
        }
        if self.duty_cycle_min > self.duty_cycle_max {
            return Err(HopperError::invalid(
                "duty_cycle_min",
                format!(
                    "{} exceeds duty_cycle_max = {}",
                    Shown(self.duty_cycle_min),
                    Shown(self.duty_cycle_max)
                ),
            ));
        }
        Ok(())
    }

    /// The set as a complete TOML document (every field, with its unit as a comment).
    pub fn to_toml_string(&self) -> String {
        let mut out = String::from("# hopper parameter set (every value SI, pressures absolute)\n");
        for spec in FIELDS {
            out.push_str(&format!(
                "{} = {:?}  # {}\n",
                spec.name,
                spec.get(self),
                spec.unit
            ));
        }
        for name in ["hose_flow_regime", "pwm_off_state"] {
            if let Ok(ParamValue::Choice(c)) = self.get(name) {
                out.push_str(&format!("{name} = \"{c}\"\n"));
            }
        }
        out
    }
}

fn choice_name(name: &str, value: &str) -> Result<&'static str> {
    let options: &[&'static str] = match name {
        "hose_flow_regime" => &["laminar", "turbulent"],
        "pwm_off_state" => &["exhaust", "closed"],
        _ if field(name).is_some() => return Err(HopperError::invalid(name, "expects a number")),
        _ => return Err(unknown(name)),
    };
    options
        .iter()
        .find(|o| **o == value)
        .copied()
        .ok_or_else(|| HopperError::invalid(name, format!("{value:?} is not one of {options:?}")))
}

fn unknown(name: &str) -> HopperError {
    HopperError::invalid(name, "unknown parameter")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_broken_relation_names_the_field_that_was_changed() {
        let p = Params::preset("default").unwrap();
        for (named, other) in RELATIONS {
            assert!(
                field(named).is_some() && field(other).is_some(),
                "{named}, {other}"
            );
        }
        let name_of = |changes: &[(&str, Change<'_>)]| match p.with_changes(changes) {
            Err(HopperError::InvalidParameter { name, reason }) => (name, reason),
            other => panic!("{other:?}"),
        };
        let (name, reason) = name_of(&[("stroke_m", Change::Number(0.1))]);
        assert_eq!(name, "stroke_m");
        assert_eq!(reason, "control_stroke_max_m = 0.145 m exceeds stroke_m = 0.1 m");
        assert_eq!(
            name_of(&[("atmospheric_pressure_pa", Change::Number(3e5))]).0,
            "atmospheric_pressure_pa"
        );
        assert_eq!(
            name_of(&[("static_friction_n", Change::Number(1.0))]).0,
            "static_friction_n"
        );
        let from_file = Params::from_toml_str("base = \"default\"\nstroke_m = 0.1\n").unwrap_err();
        assert!(matches!(from_file, HopperError::InvalidParameter { ref name, .. } if name == "stroke_m"));
        // Changing both sides names the field the check names, as before.
        let both = [
            ("static_friction_n", Change::Number(1.0)),
            ("dynamic_friction_n", Change::Number(2.0)),
        ];
        assert_eq!(name_of(&both).0, "dynamic_friction_n");
        // Numbers and choice names convert into a change; a bad choice is named.
        let changed = p
            .with_changes(&[
                ("pwm_off_state", "closed".into()),
                ("supply_pressure_pa", 3e5.into()),
            ])
            .unwrap();
        assert_eq!(changed.pwm_off_state, PwmOffState::Closed);
        assert_eq!(changed.supply_pressure_pa, 3e5);
        assert_eq!(name_of(&[("pwm_off_state", "open".into())]).0, "pwm_off_state");
    }

    #[test]
    fn presets_are_complete_and_valid() {
        for name in preset_names() {
            let text = preset_toml(name).unwrap();
            let table: toml::Table = text.parse().unwrap();
            for field in names() {
                assert!(table.contains_key(field), "preset {name} lacks {field}");
            }
            Params::preset(name).unwrap();
        }
    }

    #[test]
    fn bad_values_name_the_field() {
        for spec in FIELDS {
            for bad in [f64::NAN, f64::INFINITY, -1e30] {
                let mut p = Params::default();
                let err = p.set(spec.name, ParamValue::Float(bad)).unwrap_err();
                match err {
                    HopperError::InvalidParameter { name, .. } => assert_eq!(name, spec.name),
                    other => panic!("unexpected {other}"),
                }
                assert_eq!(p, Params::default(), "a failed set must leave the set unchanged");
            }
        }
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let err = Params::from_toml_str("base = \"default\"\nlegmass = 1.0").unwrap_err();
        assert!(err.to_string().contains("legmass"));
        let err = Params::default()
            .set("pwm_off_state", ParamValue::Choice("open"))
            .unwrap_err();
        assert!(err.to_string().contains("pwm_off_state"));
    }

    #[test]
    fn serde_output_reads_back_as_the_same_set() {
        let p = Params::preset("paper").unwrap();
        let text = toml::to_string(&p).unwrap();
        assert!(text.contains("hose_flow_regime = \"turbulent\""), "{text}");
        assert_eq!(Params::from_toml_str(&text).unwrap(), p);
    }

    #[test]
    fn toml_round_trip() {
        let p = Params::preset("paper").unwrap();
        assert_eq!(Params::from_toml_str(&p.to_toml_string()).unwrap(), p);
    }
}
