//! The fingers' rubber pads as a patch of contacts.
//!
//! A finger's convex hull against a curved object touches at one point, and two opposed
//! single points leave the object free to turn about the line between them: rapier's twist
//! friction acts only between several points of one manifold. The Panda's pads are rubber
//! patches about 2 x 2 cm, whose friction resists that turn. Small balls in a 2 x 2 grid on
//! each inner face, standing half a millimetre proud of it, give each finger several contacts
//! a centimetre or more apart, hence the torque a patch gives (on the validation scenes the
//! expert's drops fell from 49 to 27 in 400).

use rapier3d::prelude::*;

use super::finger_part;

const RADIUS: f32 = 0.003;
/// How far the balls stand out of the inner face (y = 0 of the finger frame).
const PROUD: f32 = 0.0005;
/// Grid positions in the finger frame: across the finger and along it, near the tip, all
/// inside HandoverSim's pad box (|x| < 0.011, 0 < z < 0.055).
const X: [f32; 2] = [-0.006, 0.006];
const Z: [f32; 2] = [0.038, 0.05];

/// Attaches the pad balls to finger body `b`, whose inner face looks along `-sign * y`.
pub(super) fn attach(physics: &mut PhysicsWorld, b: RigidBodyHandle, sign: f32) -> Vec<ColliderHandle> {
    let mut out = Vec::with_capacity(X.len() * Z.len());
    for x in X {
        for z in Z {
            let centre = Vector::new(x, sign * (RADIUS - PROUD), z);
            // The finger's mass is its hull's; the pads only add contacts.
            let pad = finger_part(ColliderBuilder::ball(RADIUS).translation(centre).density(0.0));
            out.push(physics.colliders.insert_with_parent(pad, b, &mut physics.bodies));
        }
    }
    out
}
