//! Reading the narrow phase for the rules: who touches whom, and where on the fingers.

use rapier3d::prelude::*;

use super::World;

/// HandoverSim's finger-pad box in each finger's frame.
const PAD_X: f32 = 0.011;
const PAD_Y: f32 = 0.009;
const PAD_Z: (f32, f32) = (0.0, 0.055);

#[derive(Clone, Copy, Debug, Default)]
pub struct Contacts {
    /// Any robot part touches the human hand.
    pub human: bool,
    /// The first robot link (arm order, then the fingers) found touching the hand.
    pub human_link: Option<crate::robot::Link>,
    /// Each finger touches the object (anywhere).
    pub fingers: [bool; 2],
    /// Each finger touches the object inside its pad box.
    pub pads: [bool; 2],
    /// A robot part other than the finger pads touches the object.
    pub other_robot: bool,
    /// The object touches the table.
    pub table: bool,
}

impl World {
    /// Contact points between two colliders with a gap of at most the tolerance, in the first
    /// collider's frame.
    fn touch_points(&self, a: ColliderHandle, b: ColliderHandle) -> Vec<Vector> {
        let tol = self.config.contact_tolerance as f32;
        let Some(pair) = self.physics.narrow_phase.contact_pair(a, b) else { return Vec::new() };
        let PairContacts::Rigid(r) = &pair.contacts else { return Vec::new() };
        let flipped = pair.collider1 != a;
        let mut out = Vec::new();
        for m in &r.manifolds {
            // The manifold's points are in the sub-shapes' frames; for the fingers (plain
            // convex hulls) that is the collider frame itself.
            for p in &m.points {
                if p.dist <= tol {
                    out.push(if flipped { p.local_p2 } else { p.local_p1 });
                }
            }
        }
        out
    }

    fn touching(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        !self.touch_points(a, b).is_empty()
    }

    /// Contact points of a finger's colliders (its hull and its pads) with `b`, in the
    /// finger's frame.
    fn finger_points(&self, i: usize, b: ColliderHandle) -> Vec<Vector> {
        let mut out = self.touch_points(self.finger_colliders[i], b);
        for pc in &self.pad_colliders[i] {
            let offset =
                self.physics.colliders[*pc].position_wrt_parent().map(|p| p.translation).unwrap_or_default();
            out.extend(self.touch_points(*pc, b).into_iter().map(|p| p + offset));
        }
        out
    }

    pub fn contacts(&self) -> Contacts {
        let robot_links =
            super::ARM_LINKS.iter().chain(&[crate::robot::Link::LeftFinger, crate::robot::Link::RightFinger]);
        let arm = self.link_colliders.iter().map(|c| self.touching(*c, self.hand_collider));
        let fingers = (0..2).map(|i| !self.finger_points(i, self.hand_collider).is_empty());
        let human_link = arm.chain(fingers).zip(robot_links).find(|(t, _)| *t).map(|(_, l)| *l);
        let mut c = Contacts {
            human: human_link.is_some(),
            human_link,
            table: self.touching(self.object_collider, self.table_collider),
            ..Default::default()
        };
        for i in 0..2 {
            let pts = self.finger_points(i, self.object_collider);
            c.fingers[i] = !pts.is_empty();
            let in_pad =
                |p: &Vector| p.x.abs() < PAD_X && p.y.abs() < PAD_Y && p.z > PAD_Z.0 && p.z < PAD_Z.1;
            c.pads[i] = pts.iter().any(in_pad);
            if pts.iter().any(|p| !in_pad(p)) {
                c.other_robot = true;
            }
        }
        if self.link_colliders.iter().any(|l| self.touching(*l, self.object_collider)) {
            c.other_robot = true;
        }
        c
    }
}
