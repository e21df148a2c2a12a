//! The inputs an inverse model may take, computed from the apexes a controller has measured.

use crate::error::{HopperError, Result};

/// One input of the inverse model. `h_k` is the measured apex foot height at which the next
/// hop starts, `h_{k-1}` the apex before it, `u_{k-1}` the control of the hop that ended at
/// `h_k`, and the target the apex height the next hop should reach.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    /// `apex_m`: `h_k`, m.
    Apex,
    /// `apex_change_m`: `h_k - h_{k-1}`, m (the hop-to-hop rate of the apex height).
    ApexChange,
    /// `previous_apex_m`: `h_{k-1}`, m.
    PreviousApex,
    /// `previous_control`: `u_{k-1}`, in the control's units.
    PreviousControl,
    /// `target_apex_m`: the desired apex of the next hop, m.
    TargetApex,
}

impl Feature {
    pub const ALL: [Feature; 5] = [
        Feature::Apex,
        Feature::ApexChange,
        Feature::PreviousApex,
        Feature::PreviousControl,
        Feature::TargetApex,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Feature::Apex => "apex_m",
            Feature::ApexChange => "apex_change_m",
            Feature::PreviousApex => "previous_apex_m",
            Feature::PreviousControl => "previous_control",
            Feature::TargetApex => "target_apex_m",
        }
    }

    pub fn from_name(name: &str) -> Result<Feature> {
        Feature::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| {
                let known: Vec<_> = Feature::ALL.iter().map(|f| f.name()).collect();
                HopperError::bad_model(format!("unknown input `{name}` (known: {})", known.join(", ")))
            })
    }
}

/// What a controller remembers of the last two apexes and the last control.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HopHistory {
    pub apex_m: Option<f64>,
    pub previous_apex_m: Option<f64>,
    pub previous_control: Option<f64>,
}

impl HopHistory {
    /// A history that starts at a known apex (a robot released from `height_m`), or at none.
    pub fn starting_at(height_m: Option<f64>) -> Self {
        HopHistory {
            apex_m: height_m.filter(|h| h.is_finite()),
            ..HopHistory::default()
        }
    }

    /// Records a hop that applied `control` and ended at the measured apex `apex_m`.
    pub fn record(&mut self, control: f64, apex_m: f64) {
        self.previous_apex_m = self.apex_m;
        self.apex_m = Some(apex_m).filter(|h| h.is_finite());
        self.previous_control = Some(control);
    }

    /// The value of `feature` for a next hop aiming at `target_m`, if known.
    pub fn value(&self, feature: Feature, target_m: f64) -> Option<f64> {
        let v = match feature {
            Feature::Apex => self.apex_m?,
            Feature::ApexChange => self.apex_m? - self.previous_apex_m?,
            Feature::PreviousApex => self.previous_apex_m?,
            Feature::PreviousControl => self.previous_control?,
            Feature::TargetApex => target_m,
        };
        v.is_finite().then_some(v)
    }

    /// Fills `out` with the inputs for `features`; false if one is unknown.
    pub fn inputs(&self, features: &[Feature], target_m: f64, out: &mut Vec<f64>) -> bool {
        out.clear();
        for &f in features {
            match self.value(f, target_m) {
                Some(v) => out.push(v),
                None => return false,
            }
        }
        true
    }
}
