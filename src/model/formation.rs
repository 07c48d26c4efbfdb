//! The mission's plan of the formation once the group moves: each member's place on the course,
//! `ahead_m` further along it than the leader and `left_m` to its left — the same rule the robots
//! follow. Found from the leader's estimated position: its progress along the course is the arc
//! length of the course point nearest it.
//!
//! Why not a rigid offset in the leader's frame: on a curve a member 3 m ahead is tens of degrees
//! and a fraction of a metre off that offset, and a member first seen mid-run would be initialized
//! with the leader's heading instead of its own.

use std::collections::BTreeMap;

use nalgebra::Point2;

use super::course::Course;
use super::pose::{LandmarkFrame, Pose2};

/// Sampling step of the search for the nearest course point (refined afterwards).
const SEARCH_STEP_M: f64 = 0.05;
/// Half-width of the search around the last progress: the leader's belief moves little between
/// two looks; a course that passes near itself elsewhere is not confused with where it is.
const TRACK_WINDOW_M: f64 = 3.0;

#[derive(Debug, Clone, PartialEq)]
pub struct Formation {
    /// The course in the surveyed frame, as configured.
    course: Course,
    frame: LandmarkFrame,
    /// Each member's (ahead, left) of the leader along the course.
    places: BTreeMap<String, (f64, f64)>,
}

impl Formation {
    pub fn new(course: Course, frame: LandmarkFrame, places: BTreeMap<String, (f64, f64)>) -> Self {
        Self { course, frame, places }
    }

    /// The leader's progress along the course (arc length) for its position in the world frame:
    /// the nearest course point, within a few metres of `near_s` when given, else over the lap.
    pub fn progress(&self, leader_world: &Point2<f64>, near_s: Option<f64>) -> f64 {
        let p = self.frame.surveyed_from_world(&Pose2::new(leader_world.x, leader_world.y, 0.0));
        let within = match near_s {
            Some(s) => (s - TRACK_WINDOW_M, s + TRACK_WINDOW_M),
            None => (0.0, self.course.lap_length_m()),
        };
        self.course.nearest_s(p.x_m, p.y_m, within, SEARCH_STEP_M)
    }

    /// Where member `id` should be (world frame, heading along the course) when the leader is `s`
    /// along the course; `None` for a robot not in the formation.
    pub fn place(&self, id: &str, s: f64) -> Option<Pose2> {
        let (ahead, left) = *self.places.get(id)?;
        Some(self.frame.world_from_surveyed(&self.course.offset_pose(s, ahead, left)))
    }

    /// Every member's place (world frame) when the leader is `s` along the course.
    pub fn positions(&self, s: f64) -> BTreeMap<String, Point2<f64>> {
        self.places.keys().filter_map(|id| Some((id.clone(), self.place(id, s)?.position()))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::course::Segment;
    use std::f64::consts::PI;

    /// A circle of radius 2 m about (0, 2), driven counter-clockwise from the origin heading +x,
    /// in a world frame rotated 90° and shifted from the surveyed one.
    fn circle() -> Formation {
        let course = Course::new(
            Pose2::new(0.0, 0.0, 0.0),
            vec![Segment::Arc { radius_m: 2.0, sweep_rad: 2.0 * PI }],
            true,
        );
        let frame = LandmarkFrame::from_landmarks(Point2::new(1.0, -1.0), Point2::new(1.0, 4.0)).unwrap();
        Formation::new(course, frame, BTreeMap::from([("m".to_owned(), (PI, 0.5))]))
    }

    #[test]
    fn a_member_a_quarter_circle_ahead_heads_a_quarter_turn_from_the_leader() {
        // In the surveyed frame: the leader at s = 0 is at (0, 0) heading 0; π m ahead on a circle
        // of radius 2 m is a quarter turn on, at angle −π/2 + π/2 = 0 from the centre (0, 2):
        // (2, 2), heading π/2; 0.5 m to its left is towards the centre: (1.5, 2).
        let f = circle();
        let place = f.place("m", 0.0).unwrap();
        let expected = f.frame.world_from_surveyed(&Pose2::new(1.5, 2.0, PI / 2.0));
        assert!(place.distance_to(&expected) < 1e-9, "{place:?} vs {expected:?}");
        assert!((crate::model::angle::wrap_angle(place.heading_rad - expected.heading_rad)).abs() < 1e-9);
        // The leader's heading there would be 0 in the surveyed frame: the member's differs by 90°.
        assert!(f.place("nobody", 0.0).is_none());
    }

    #[test]
    fn progress_is_the_nearest_course_point_and_follows_the_leader() {
        let f = circle();
        // A leader 0.1 m outside the course at angle −π/2 + 1 rad around the centre: s = 2 m.
        let a = -PI / 2.0 + 1.0;
        let at = |r: f64| {
            let p = Pose2::new(r * a.cos(), 2.0 + r * a.sin(), 0.0);
            f.frame.world_from_surveyed(&p).position()
        };
        let s = f.progress(&at(2.1), None);
        assert!((s - 2.0).abs() < 1e-4, "s = {s}");
        // Near the last progress, a lap later: the same point, found as the later lap's.
        let lap = 4.0 * PI;
        let s = f.progress(&at(1.9), Some(lap + 1.5));
        assert!((s - (lap + 2.0)).abs() < 1e-4, "s = {s}");
    }
}
