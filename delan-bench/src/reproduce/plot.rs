//! Figures of `delan reproduce`: what each figure shows (panels, series, colours), built
//! from the experiments' JSON, and the functions that draw them (`draw` with plotters,
//! feature `figures`).
//!
//! Three kinds cover the thesis' figures: line panels (optionally with a percentile band and
//! a log y axis), grouped box plots over categories, and x-y paths. Without the `figures`
//! feature the figure functions draw nothing and REPORT.md says so ([`NOT_DRAWN`](crate::reproduce::plot::NOT_DRAWN)): the
//! JSON, the claims and the report are the same either way.

use super::row::Row;

#[cfg(feature = "figures")]
mod draw;
#[cfg(feature = "figures")]
pub use draw::{bar_figure, box_figure, line_figure, path_figure};
#[cfg(feature = "figures")]
pub use plotters::style::RGBColor;
#[cfg(not(feature = "figures"))]
pub use undrawn::*;

/// Whether this build draws the figures (feature `figures`).
pub const DRAWN: bool = cfg!(feature = "figures");

/// What the log and REPORT.md say in place of the figures in a build without them.
pub const NOT_DRAWN: &str = "figures not drawn: this build of delan has no `figures` feature \
                             (plotters); the JSON files hold every number";

/// Colours shared by every figure: truth black, DeLaN red, FF-NN blue, RNE purple, PD green.
pub mod colors {
    use super::{RGBColor, Row};
    pub const TRUTH: RGBColor = RGBColor(0, 0, 0);
    pub const DELAN: RGBColor = RGBColor(214, 39, 40);
    pub const FFNN: RGBColor = RGBColor(31, 119, 180);
    pub const RNE: RGBColor = RGBColor(148, 103, 189);
    pub const PD: RGBColor = RGBColor(44, 160, 44);
    pub const GREY: RGBColor = RGBColor(127, 127, 127);
    pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
    /// `delan-softplus`, the primary row's activation ablation: a dark red.
    pub const DELAN_SOFTPLUS: RGBColor = RGBColor(120, 20, 20);

    /// Colours of the additional DeLaN rows: none grey (the extrapolation band is grey) and
    /// none of the fixed rows' or the baselines' (orange, brown, pink).
    const EXTRA: [RGBColor; 5] = [
        RGBColor(23, 190, 207),
        RGBColor(188, 189, 34),
        RGBColor(255, 152, 150),
        RGBColor(0, 95, 95),
        RGBColor(90, 60, 140),
    ];

    /// The colour of a model by name: the shipped priors' rows a fixed colour each, another
    /// `delan-<prior>` one of the extra colours by its name.
    pub fn model(name: &str) -> RGBColor {
        row(&Row::named(name))
    }

    /// The colour of a row ([`model`] of its name).
    pub(crate) fn row(row: &Row) -> RGBColor {
        match row {
            Row::Delan => DELAN,
            Row::Ffnn => FFNN,
            Row::Rne => RNE,
            Row::Pd => PD,
            // The ablation's colour is the primary row's, darkened: it is that row, but for
            // its hidden layers.
            Row::DelanSoftplus => DELAN_SOFTPLUS,
            Row::DelanPrior(prior) => match prior.as_str() {
                "energy" => EXTRA[0],
                "friction" => EXTRA[1],
                "residual" => EXTRA[2],
                "thesis" => EXTRA[3],
                // By the row's whole name, so a prior keeps its colour in every figure.
                _ => {
                    let h = row
                        .to_string()
                        .bytes()
                        .fold(0usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize));
                    EXTRA[h % EXTRA.len()]
                }
            },
            Row::RnePayload | Row::Kind(_) => GREY,
        }
    }
}

/// The display name of a row ([`model_label`] of its name).
pub(crate) fn row_label(row: &Row) -> String {
    model_label(&row.to_string()).to_string()
}

/// The display name of a model.
pub fn model_label(name: &str) -> &str {
    match Row::named(name) {
        Row::Delan => "DeLaN",
        Row::Ffnn => "FF-NN",
        Row::Rne => "RNE (analytical)",
        Row::Pd => "PD only",
        _ => name,
    }
}

/// One curve of a line panel.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// (x, low, high) of a shaded band, e.g. the 5th-95th percentile over seeds.
    pub band: Option<Vec<(f64, f64, f64)>>,
    pub markers: bool,
    pub dashed: bool,
    pub width: u32,
    /// False for points of separate conditions: markers with the band as error bars, no
    /// line between them.
    pub joined: bool,
}

impl Series {
    pub fn line(name: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            color,
            points,
            band: None,
            markers: false,
            dashed: false,
            width: 2,
            joined: true,
        }
    }

    /// Points of separate conditions: markers and error bars, no connecting line.
    pub fn unjoined(mut self) -> Self {
        self.joined = false;
        self.markers = true;
        self
    }

    pub fn with_markers(mut self) -> Self {
        self.markers = true;
        self
    }

    pub fn with_band(mut self, band: Vec<(f64, f64, f64)>) -> Self {
        self.band = Some(band);
        self
    }

    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// One panel of line plots.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_y: bool,
    pub series: Vec<Series>,
    /// Shaded x intervals (the thesis greys out test regions).
    pub shade: Vec<(f64, f64)>,
    /// Vertical separators with a label at the top (e.g. character boundaries).
    pub marks: Vec<(f64, String)>,
    /// A categorical x axis: category i sits at x = i, labelled with its name, over
    /// [-0.5, n - 0.5] (empty: a numeric axis over the data's range).
    pub categories: Vec<String>,
}

/// One group of boxes (one model) of a box panel: per category, the values over runs.
#[derive(Clone, Debug)]
pub struct BoxGroup {
    pub name: String,
    pub color: RGBColor,
    /// Per category (same order as [`BoxPanel::categories`]).
    pub values: Vec<Vec<f64>>,
}

/// Box plots of several groups over categories.
#[derive(Clone, Debug, Default)]
pub struct BoxPanel {
    pub title: String,
    pub y_label: String,
    pub x_label: String,
    pub categories: Vec<String>,
    pub groups: Vec<BoxGroup>,
}

/// One panel of x-y paths (task space), drawn with equal axis scales.
#[derive(Clone, Debug, Default)]
pub struct PathPanel {
    pub title: String,
    pub desired: Vec<(f64, f64)>,
    pub executed: Vec<(f64, f64)>,
}

/// The figure functions of a build without plotters: they draw nothing (see [`NOT_DRAWN`]).
#[cfg(not(feature = "figures"))]
mod undrawn {
    use super::{BoxPanel, Panel, PathPanel};
    use anyhow::Result;
    use std::path::Path;

    /// An sRGB colour, in place of plotters' type of the same name and shape.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct RGBColor(pub u8, pub u8, pub u8);

    pub fn line_figure(_: &Path, _: &str, _: &[Panel], _: usize, _: (u32, u32)) -> Result<()> {
        Ok(())
    }

    pub fn box_figure(_: &Path, _: &str, _: &[BoxPanel], _: usize, _: (u32, u32)) -> Result<()> {
        Ok(())
    }

    pub fn path_figure(
        _: &Path,
        _: &str,
        _: &[(String, Vec<PathPanel>)],
        _: (&str, &str),
        _: u32,
    ) -> Result<()> {
        Ok(())
    }

    pub fn bar_figure(
        _: &Path,
        _: &str,
        _: &str,
        _: &[String],
        _: &[(String, RGBColor, Vec<f64>)],
        _: f64,
    ) -> Result<()> {
        Ok(())
    }
}
