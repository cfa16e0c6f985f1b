//! The rows of the experiments' results: which model, or which fixed reference, a run, a
//! table line or a curve belongs to. [`Row`] names the rows of the learning experiments
//! (the references PD and RNE, the FF-NN, the DeLaN rows, the registered model kinds and
//! payload's oracle); [`MpcRow`] the forward models of `mpc`, a vocabulary of its own.
//!
//! The results (JSON, REPORT.md, the figures' legends) name rows by their `Display`
//! strings, which are exactly the strings the experiments wrote before these types
//! existed (`pd`, `delan-energy`, `aba-true`, ...), so results written by an older delan
//! read back as the same rows; parsing a row's string gives the row back.
use anyhow::{bail, Result};
use delan_control::ModelKind;
use std::fmt;
use std::str::FromStr;

/// One row of a learning experiment. Its `Debug` is its string's (`"pd"`), so a job list of
/// rows names its items as the job lists of strings did (the shards' item texts).
#[derive(Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) enum Row {
    /// `pd`: the PD controller alone, no feed-forward.
    Pd,
    /// `rne`: analytical RNE with the robot's nominal parameters.
    Rne,
    /// `rne-payload`: payload's oracle, RNE of the plant's current model, which from the
    /// payload pass on knows the payload exactly.
    RnePayload,
    /// `ffnn`: the FF-NN.
    Ffnn,
    /// `delan`: the thesis' DeLaN, the primary row the claims judge.
    Delan,
    /// `delan-softplus`: the activation ablation of the primary row (the profile's
    /// `activation_ablation`): the thesis' DeLaN with SoftPlus hidden layers instead of ReLU,
    /// everything else (prior, sizes, learning rate) the primary row's. Its string is matched
    /// before `delan-<prior>`'s, so a registered prior named `softplus` cannot be a row.
    DelanSoftplus,
    /// `delan-<prior>`: a DeLaN with a registered prior beside the primary row (the
    /// profile's `extra_priors`, friction-prior's priors).
    DelanPrior(String),
    /// A registered model kind by its name (`gpr`, `svr`, `lwpr`, or one of one's own).
    Kind(String),
}

impl Row {
    /// The row a result names; every string is a row (a name that is none of the others is
    /// a model kind's, which the catalog checks where the kind is built).
    pub(crate) fn named(name: &str) -> Row {
        match name {
            "pd" => Row::Pd,
            "rne" => Row::Rne,
            "rne-payload" => Row::RnePayload,
            "ffnn" => Row::Ffnn,
            "delan" => Row::Delan,
            "delan-softplus" => Row::DelanSoftplus,
            other => match other.strip_prefix("delan-") {
                Some(prior) => Row::DelanPrior(prior.to_string()),
                None => Row::Kind(other.to_string()),
            },
        }
    }

    /// The DeLaN row of `prior`: `delan-<prior>`.
    pub(crate) fn delan(prior: &str) -> Row {
        Row::DelanPrior(prior.to_string())
    }

    /// True if `name` is this row's string (its `Display`), without writing it.
    pub(crate) fn is(&self, name: &str) -> bool {
        match self {
            Row::DelanPrior(p) => {
                name != "delan-softplus" && name.strip_prefix("delan-") == Some(p.as_str())
            }
            Row::Kind(k) => name == k,
            fixed => name == fixed.to_string(),
        }
    }

    /// True for the rows that learn; PD, RNE and the oracle are fixed references.
    pub(crate) fn learns(&self) -> bool {
        !matches!(self, Row::Pd | Row::Rne | Row::RnePayload)
    }

    /// The control loop's model of the row: every DeLaN row is a DeLaN, the oracle an RNE
    /// (of the plant's model), a kind's name is parsed as `delan online --model` does.
    pub(crate) fn kind(&self) -> Result<ModelKind> {
        Ok(match self {
            Row::Pd => ModelKind::Pd,
            Row::Rne | Row::RnePayload => ModelKind::Rne,
            Row::Ffnn => ModelKind::Ffnn,
            Row::Delan | Row::DelanSoftplus | Row::DelanPrior(_) => ModelKind::Delan,
            Row::Kind(k) => k.parse()?,
        })
    }
}

impl fmt::Display for Row {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Row::Pd => f.write_str("pd"),
            Row::Rne => f.write_str("rne"),
            Row::RnePayload => f.write_str("rne-payload"),
            Row::Ffnn => f.write_str("ffnn"),
            Row::Delan => f.write_str("delan"),
            Row::DelanSoftplus => f.write_str("delan-softplus"),
            Row::DelanPrior(p) => write!(f, "delan-{p}"),
            Row::Kind(k) => f.write_str(k),
        }
    }
}

impl fmt::Debug for Row {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&self.to_string(), f)
    }
}

/// A result's row, stored as its string, is `row` if it is `row`'s string.
impl PartialEq<Row> for String {
    fn eq(&self, row: &Row) -> bool {
        row.is(self)
    }
}

impl FromStr for Row {
    type Err = std::convert::Infallible;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Ok(Row::named(s))
    }
}

/// One row of `mpc`: a forward model the controller predicts with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) enum MpcRow {
    /// `delan-inverse`: a DeLaN trained on the torque, its forward model derived.
    DelanInverse,
    /// `delan-combined`: a DeLaN trained on the torque and the acceleration.
    DelanCombined,
    /// `ffnn-forward`: an FF-NN trained on the acceleration.
    FfnnForward,
    /// `aba-true`: ABA of the plant's own rigid-body model (the reference).
    AbaTrue,
    /// `aba-perturbed`: ABA with the inertias perturbed (the nominal model's stand-in).
    AbaPerturbed,
}

impl MpcRow {
    /// Every row, in table order.
    pub(crate) const ALL: [MpcRow; 5] = [
        MpcRow::DelanInverse,
        MpcRow::DelanCombined,
        MpcRow::FfnnForward,
        MpcRow::AbaTrue,
        MpcRow::AbaPerturbed,
    ];

    /// The name in the results.
    pub(crate) fn name(self) -> &'static str {
        match self {
            MpcRow::DelanInverse => "delan-inverse",
            MpcRow::DelanCombined => "delan-combined",
            MpcRow::FfnnForward => "ffnn-forward",
            MpcRow::AbaTrue => "aba-true",
            MpcRow::AbaPerturbed => "aba-perturbed",
        }
    }

    /// True for the trained rows; the two ABA rows are rigid-body references.
    pub(crate) fn learns(self) -> bool {
        !matches!(self, MpcRow::AbaTrue | MpcRow::AbaPerturbed)
    }
}

impl fmt::Display for MpcRow {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MpcRow {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        match MpcRow::ALL.into_iter().find(|r| r.name() == s) {
            Some(r) => Ok(r),
            None => bail!(
                "mpc: unknown row '{s}' ({})",
                MpcRow::ALL.map(MpcRow::name).join(", ")
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_writes_and_reads_back_its_string() {
        let rows = [
            (Row::Pd, "pd"),
            (Row::Rne, "rne"),
            (Row::RnePayload, "rne-payload"),
            (Row::Ffnn, "ffnn"),
            (Row::Delan, "delan"),
            (Row::DelanSoftplus, "delan-softplus"),
            (Row::delan("energy"), "delan-energy"),
            (Row::delan("thesis"), "delan-thesis"),
            (Row::Kind("gpr".into()), "gpr"),
        ];
        for (row, name) in rows {
            assert_eq!(row.to_string(), name);
            assert_eq!(Row::named(name), row, "{name}");
            assert!(row.is(name) && name.to_string() == row, "{name}");
            // A job list's item text (the shards') is the string's.
            assert_eq!(format!("{row:?}"), format!("{name:?}"));
        }
        assert!(!Row::Delan.is("delan-energy") && !Row::delan("energy").is("delan"));
        assert!(!Row::delan("energy").is("delan-friction") && !Row::Pd.is("rne"));
        assert_eq!(Row::named("delan-friction"), Row::delan("friction"));
        // The ablation's string is never read as a prior's row.
        assert!(!Row::delan("softplus").is("delan-softplus"));
        assert_eq!(Row::DelanSoftplus.kind().unwrap(), ModelKind::Delan);
        assert!(!Row::RnePayload.learns() && Row::Kind("svr".into()).learns());
        for r in MpcRow::ALL {
            assert_eq!(r.to_string().parse::<MpcRow>().unwrap(), r);
        }
        assert!("delan".parse::<MpcRow>().is_err());
    }
}
