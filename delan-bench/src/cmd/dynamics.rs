//! `delan dynamics`: rigid-body dynamics of a robot for each case of a JSON file, so any robot
//! can be checked against another tool (Pinocchio, RBDL, ...) from the shell.
//!
//! Input: the layout of the reference files in `delan-sim/tests/data/` — an object with a
//! `cases` array (or a bare array) of `{q, v, a, tau_in}`. Output per case, with the reference
//! files' field names: `tau_rnea = RNEA(q, v, a)`, `M = CRBA(q)` (rows), `nle = c(q, v) + g(q)`,
//! `g = g(q)`, `qdd_aba = ABA(q, v, tau_in)`.
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use delan_sim::cases::{parse_cases, Case};
use delan_sim::{aba, crba, gravity, nonlinear_effects, rnea, Data, Model, UrdfOptions};
use serde::Serialize;

#[derive(Args, Debug)]
pub struct DynamicsArgs {
    /// Robot of the catalog (`delan dynamics --help` lists them).
    #[arg(long, conflicts_with = "urdf", required_unless_present = "urdf")]
    pub robot: Option<String>,
    /// URDF file to load instead of a bundled robot (gravity (0, 0, -9.81) unless its
    /// --robot-profile says otherwise).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// The --urdf robot's JSON profile; only its loading options (gravity, base_link, lock)
    /// matter here.
    #[arg(long, requires = "urdf")]
    pub robot_profile: Option<PathBuf>,
    /// Joints to lock at position 0, comma separated.
    #[arg(long, value_delimiter = ',')]
    pub lock: Vec<String>,
    /// Link to use as the fixed base (default: the URDF's root link).
    #[arg(long)]
    pub base_link: Option<String>,
    /// JSON file of cases {q, v, a, tau_in}.
    #[arg(long)]
    pub input: PathBuf,
    /// Print JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct CaseOut {
    tau_rnea: Vec<f64>,
    #[serde(rename = "M")]
    m: Vec<Vec<f64>>,
    nle: Vec<f64>,
    g: Vec<f64>,
    qdd_aba: Vec<f64>,
}

#[derive(Serialize)]
struct Output<'a> {
    robot: &'a str,
    root_link: &'a str,
    joint_names: Vec<&'a str>,
    gravity: [f64; 3],
    cases: Vec<CaseOut>,
}

fn load_model(args: &DynamicsArgs, catalog: &delan_control::Catalog) -> Result<Model> {
    let (text, mut options, source) = match (&args.robot, &args.urdf) {
        (Some(name), None) => {
            let robot = catalog.robot(name)?;
            (
                robot.urdf.text.to_string(),
                robot.urdf.options.clone(),
                format!("robot `{name}`"),
            )
        }
        (None, Some(path)) => {
            delan_core::io::preflight::check_input_file(path)?;
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read URDF file {}", path.display()))?;
            let options = match &args.robot_profile {
                Some(p) => delan_control::robots::RobotProfile::read(p)?.urdf_options()?,
                None => UrdfOptions::new(),
            };
            (text, options, format!("URDF {}", path.display()))
        }
        _ => bail!("give exactly one of --robot and --urdf"),
    };
    for joint in args.lock.iter().map(|s| s.trim()).filter(|s| !s.is_empty()) {
        options = options.lock(joint);
    }
    if let Some(base) = &args.base_link {
        options = options.base_link(base.clone());
    }
    delan_sim::model_from_str(&text, &options).with_context(|| format!("cannot load {source}"))
}

fn evaluate(model: &Model, data: &mut Data, index: usize, case: &Case) -> Result<CaseOut> {
    for (what, x) in [
        ("q", &case.q),
        ("v", &case.v),
        ("a", &case.a),
        ("tau_in", &case.tau_in),
    ] {
        if x.len() != model.nv() {
            bail!(
                "case {index}: `{what}` has {} entries, the robot has {} joints",
                x.len(),
                model.nv()
            );
        }
        if x.iter().any(|v| !v.is_finite()) {
            bail!("case {index}: `{what}` is not finite");
        }
    }
    let tau_rnea = rnea(model, data, &case.q, &case.v, &case.a)
        .as_slice()
        .to_vec();
    let nle = nonlinear_effects(model, data, &case.q, &case.v)
        .as_slice()
        .to_vec();
    let g = gravity(model, data, &case.q).as_slice().to_vec();
    let mm = crba(model, data, &case.q);
    let m: Vec<Vec<f64>> = (0..model.nv())
        .map(|r| mm.row(r).iter().copied().collect())
        .collect();
    let qdd_aba = aba(model, data, &case.q, &case.v, &case.tau_in)
        .as_slice()
        .to_vec();
    // Finite inputs can still overflow (q = v = 1e308): JSON would print such a result as
    // null and the run would look fine.
    let rows: Vec<f64> = m.iter().flatten().copied().collect();
    for (what, x) in [
        ("tau_rnea", &tau_rnea),
        ("M", &rows),
        ("nle", &nle),
        ("g", &g),
        ("qdd_aba", &qdd_aba),
    ] {
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            bail!("case {index}: `{what}` is not finite (entry {i} = {}); the state overflows the dynamics", x[i]);
        }
    }
    Ok(CaseOut {
        tau_rnea,
        m,
        nle,
        g,
        qdd_aba,
    })
}

fn print_vector(name: &str, x: &[f64]) {
    let cells: Vec<String> = x.iter().map(|v| format!("{v:>14.6e}")).collect();
    println!("  {name:<8}{}", cells.join(" "));
}

pub fn run(args: DynamicsArgs, catalog: &delan_control::Catalog) -> Result<()> {
    let model = load_model(&args, catalog)?;
    delan_core::io::preflight::check_input_file(&args.input)?;
    let text = std::fs::read_to_string(&args.input)
        .with_context(|| format!("cannot read {}", args.input.display()))?;
    let cases = parse_cases(&text).with_context(|| format!("{}", args.input.display()))?;
    let mut data = Data::new(&model);
    let results = cases
        .iter()
        .enumerate()
        .map(|(i, c)| evaluate(&model, &mut data, i, c))
        .collect::<Result<Vec<_>>>()?;
    let g = model.gravity();
    if args.json {
        let out = Output {
            robot: model.name(),
            root_link: model.base_link(),
            joint_names: model.joint_names(),
            gravity: [g.x, g.y, g.z],
            cases: results,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {} joints ({}), base {}, gravity ({}, {}, {}), {} cases",
        model.name(),
        model.nv(),
        model.joint_names().join(", "),
        model.base_link(),
        g.x,
        g.y,
        g.z,
        results.len()
    );
    for (i, r) in results.iter().enumerate() {
        println!("case {i}");
        print_vector("tau_rnea", &r.tau_rnea);
        print_vector("nle", &r.nle);
        print_vector("g", &r.g);
        print_vector("qdd_aba", &r.qdd_aba);
        for (k, row) in r.m.iter().enumerate() {
            print_vector(if k == 0 { "M" } else { "" }, row);
        }
    }
    Ok(())
}
