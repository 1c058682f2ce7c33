//! `h2r robot fk|ik`: the Panda's kinematics from the command line.

use anyhow::{Context, bail};
use h2r_sim::math::{Pose, pose_from_array, pose_to_array};
use h2r_sim::robot::{self, IkOptions, Link};
use serde::Serialize;
use std::collections::BTreeMap;

use crate::output::{Format, print_json};

#[derive(clap::Subcommand, Debug)]
pub enum Robot {
    /// Forward kinematics: every link's pose.
    Fk(FkArgs),
    /// Inverse kinematics: joints that put a link at a pose.
    Ik(IkArgs),
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Frame {
    /// panda_link0.
    #[default]
    Base,
    /// The world of HandoverSim (base at 0.61, -0.50, 0.875, turned +90 deg about z).
    World,
}

impl Frame {
    fn to_base(self) -> Pose {
        match self {
            Frame::Base => Pose::identity(),
            Frame::World => robot::base_pose(),
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct FkArgs {
    /// Seven joint positions, radians, comma-separated.
    #[arg(long, allow_hyphen_values = true)]
    q: String,
    /// Each finger's position, 0 .. 0.04 m (the gripper opening is twice this).
    #[arg(long, default_value_t = 0.04, allow_hyphen_values = true)]
    finger: f64,
    #[arg(long, value_enum, default_value_t)]
    frame: Frame,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(clap::Args, Debug)]
pub struct IkArgs {
    /// Target pose x,y,z,qx,qy,qz,qw.
    #[arg(long, allow_hyphen_values = true)]
    target: String,
    /// The link to place (any FK frame, e.g. panda_hand, tcp, tip).
    #[arg(long, default_value = "panda_hand")]
    link: String,
    /// Seed configuration (default: HandoverSim's initial configuration).
    #[arg(long, allow_hyphen_values = true)]
    q0: Option<String>,
    #[arg(long, value_enum, default_value_t)]
    frame: Frame,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

pub fn parse_list(flag: &str, s: &str) -> anyhow::Result<Vec<f64>> {
    s.split(',')
        .enumerate()
        .map(|(i, x)| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("{flag}: value {} ('{}') is not a number", i + 1, x.trim()))
        })
        .collect()
}

#[derive(Serialize)]
struct LinkPose {
    position: [f64; 3],
    quaternion_xyzw: [f64; 4],
}

#[derive(Serialize)]
struct FkReport {
    frame: &'static str,
    links: BTreeMap<&'static str, LinkPose>,
}

#[derive(Serialize)]
struct IkReport {
    q: [f64; 7],
    position_error: f64,
    rotation_error: f64,
    iterations: usize,
    link: &'static str,
    frame: &'static str,
}

fn frame_name(f: Frame) -> &'static str {
    match f {
        Frame::Base => "base",
        Frame::World => "world",
    }
}

pub fn run(r: Robot) -> anyhow::Result<()> {
    match r {
        Robot::Fk(a) => {
            let q = robot::validate_joints(&parse_list("--q", &a.q)?).context("--q")?;
            let w = robot::validate_finger(a.finger).context("--finger")?;
            let f = robot::fk(&q, w).in_frame(&a.frame.to_base());
            let links = Link::ALL
                .iter()
                .filter(|l| **l != Link::Link0)
                .map(|&l| {
                    let p = pose_to_array(f.pose(l));
                    (
                        l.name(),
                        LinkPose { position: [p[0], p[1], p[2]], quaternion_xyzw: [p[3], p[4], p[5], p[6]] },
                    )
                })
                .collect();
            let rep = FkReport { frame: frame_name(a.frame), links };
            match a.format {
                Format::Json => print_json(&rep),
                Format::Text => {
                    println!("{:<18} {:>28}  {:>38}", "link", "position", "quaternion (x, y, z, w)");
                    for (n, p) in &rep.links {
                        let [x, y, z] = p.position;
                        let [qx, qy, qz, qw] = p.quaternion_xyzw;
                        println!(
                            "{n:<18} {x:>9.5} {y:>9.5} {z:>9.5}  {qx:>9.6} {qy:>9.6} {qz:>9.6} {qw:>9.6}"
                        );
                    }
                    Ok(())
                }
            }
        }
        Robot::Ik(a) => {
            let t = parse_list("--target", &a.target)?;
            let Ok(t7): Result<[f64; 7], _> = t.clone().try_into() else {
                bail!("--target: expected 7 values x,y,z,qx,qy,qz,qw, got {}", t.len());
            };
            if t7.iter().any(|v| !v.is_finite()) {
                bail!("--target: every value must be a finite number");
            }
            let qn = (t7[3] * t7[3] + t7[4] * t7[4] + t7[5] * t7[5] + t7[6] * t7[6]).sqrt();
            if (qn - 1.0).abs() > 1e-3 {
                bail!("--target: the quaternion has norm {qn:.6}, not 1");
            }
            let link = Link::parse(&a.link).with_context(|| {
                let names: Vec<_> = Link::ALL.iter().map(|l| l.name()).collect();
                format!("--link '{}': unknown link (known: {})", a.link, names.join(", "))
            })?;
            if link.moving_joints() == 0 {
                bail!("--link {}: the base does not move", a.link);
            }
            let q0 = match &a.q0 {
                Some(s) => robot::validate_joints(&parse_list("--q0", s)?).context("--q0")?,
                None => robot::READY,
            };
            let target = a.frame.to_base().inverse() * pose_from_array(&t7);
            let s = robot::solve_ik(&target, &q0, &IkOptions { link, ..Default::default() });
            let rep = IkReport {
                q: s.q,
                position_error: s.position_error,
                rotation_error: s.rotation_error,
                iterations: s.iterations,
                link: link.name(),
                frame: frame_name(a.frame),
            };
            match a.format {
                Format::Json => print_json(&rep)?,
                Format::Text => {
                    let q: Vec<String> = rep.q.iter().map(|v| format!("{v:.6}")).collect();
                    println!("q = {}", q.join(","));
                    println!(
                        "position error {:.3e} m, rotation error {:.3e} rad, {} iterations",
                        rep.position_error, rep.rotation_error, rep.iterations
                    );
                }
            }
            if !s.converged {
                bail!(
                    "--target: unreachable for {} (best residual {:.3e} m, {:.3e} rad)",
                    link.name(),
                    s.position_error,
                    s.rotation_error
                );
            }
            Ok(())
        }
    }
}
