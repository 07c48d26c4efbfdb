//! The designated course line of the experiment (§V.A): a path of straight lines, circular arcs and
//! smooth curves, parameterized by arc length. The simulator drives along it, and evaluation
//! measures deviations at fixed arc-length spacing (the paper samples every 150 mm).

use serde::{Deserialize, Serialize};

use super::pose::Pose2;

/// One piece of a course, starting where the previous one ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Segment {
    Line {
        length_m: f64,
    },
    /// Positive sweep turns left.
    Arc {
        radius_m: f64,
        sweep_rad: f64,
    },
    /// Curvature changing linearly along the length (a clothoid piece).
    Curve {
        length_m: f64,
        start_curvature: f64,
        end_curvature: f64,
    },
}

impl Segment {
    pub fn length_m(&self) -> f64 {
        match *self {
            Segment::Line { length_m } | Segment::Curve { length_m, .. } => length_m,
            Segment::Arc { radius_m, sweep_rad } => radius_m * sweep_rad.abs(),
        }
    }

    /// Curvature at distance `s` into the segment (1/m, positive to the left).
    pub fn curvature_at(&self, s: f64) -> f64 {
        match *self {
            Segment::Line { .. } => 0.0,
            Segment::Arc { radius_m, sweep_rad } => sweep_rad.signum() / radius_m,
            Segment::Curve { length_m, start_curvature, end_curvature } => {
                start_curvature + (end_curvature - start_curvature) * (s / length_m).clamp(0.0, 1.0)
            }
        }
    }

    /// The pose `s` metres into the segment from `start`.
    fn pose_at(&self, start: &Pose2, s: f64) -> Pose2 {
        match *self {
            Segment::Line { .. } => start.compose(&Pose2::new(s, 0.0, 0.0)),
            Segment::Arc { .. } => {
                let k = self.curvature_at(0.0);
                let turn = k * s;
                // Chord of a circular arc: the exact arc model of eq. (5).
                let x = crate::model::motion::arc_step(
                    &nalgebra::Vector3::zeros(),
                    &crate::model::motion::ArcInput { distance_m: s, turn_rad: turn },
                );
                start.compose(&Pose2::new(x.x, x.y, turn))
            }
            Segment::Curve { .. } => {
                // Heading is quadratic in s; integrate position with Simpson's rule on 64 panels
                // (error ~1e-10 m for the curvatures a course uses).
                let heading = |u: f64| {
                    let Segment::Curve { length_m, start_curvature, end_curvature } = *self else {
                        return 0.0;
                    };
                    start_curvature * u + (end_curvature - start_curvature) * u * u / (2.0 * length_m)
                };
                let n = 64;
                let h = s / n as f64;
                let (mut x, mut y) = (0.0, 0.0);
                for i in 0..=n {
                    let w = if i == 0 || i == n {
                        1.0
                    } else if i % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    let t = heading(i as f64 * h);
                    x += w * t.cos();
                    y += w * t.sin();
                }
                start.compose(&Pose2::new(x * h / 3.0, y * h / 3.0, heading(s)))
            }
        }
    }
}

/// A course: a start pose and segments, optionally repeated (a closed lap).
#[derive(Debug, Clone, PartialEq)]
pub struct Course {
    start: Pose2,
    segments: Vec<Segment>,
    /// Pose at the start of each segment, and the arc length there.
    starts: Vec<(Pose2, f64)>,
    lap_length_m: f64,
    repeat: bool,
}

impl Course {
    /// Builds a course. Segments of zero or negative length are skipped.
    pub fn new(start: Pose2, segments: Vec<Segment>, repeat: bool) -> Self {
        let segments: Vec<Segment> = segments.into_iter().filter(|s| s.length_m() > 0.0).collect();
        let mut starts = Vec::with_capacity(segments.len());
        let (mut pose, mut s) = (start, 0.0);
        for seg in &segments {
            starts.push((pose, s));
            pose = seg.pose_at(&pose, seg.length_m());
            s += seg.length_m();
        }
        Self { start, segments, starts, lap_length_m: s, repeat }
    }

    pub fn lap_length_m(&self) -> f64 {
        self.lap_length_m
    }

    pub fn repeats(&self) -> bool {
        self.repeat
    }

    /// Where the course ends (or, repeated, where one lap ends).
    pub fn end(&self) -> Pose2 {
        match (self.segments.last(), self.starts.last()) {
            (Some(seg), Some((p, _))) => seg.pose_at(p, seg.length_m()),
            _ => self.start,
        }
    }

    /// The segment and the distance into it at arc length `s` (wrapped by laps when repeating,
    /// clamped to the ends otherwise).
    fn locate(&self, s: f64) -> Option<(usize, f64, f64)> {
        if self.segments.is_empty() {
            return None;
        }
        let (lap, s_in_lap) = if self.repeat && self.lap_length_m > 0.0 {
            let lap = (s / self.lap_length_m).floor();
            (lap, s - lap * self.lap_length_m)
        } else {
            (0.0, s.clamp(0.0, self.lap_length_m))
        };
        let i = self.starts.partition_point(|(_, s0)| *s0 <= s_in_lap).max(1) - 1;
        Some((i, s_in_lap - self.starts[i].1, lap))
    }

    /// The pose on the course at arc length `s` (heading along the course). Before the start the
    /// course is extended straight back, so formation points behind the leader exist at t = 0.
    pub fn pose_at(&self, s: f64) -> Pose2 {
        if s < 0.0 && !self.repeat {
            return self.start.compose(&Pose2::new(s, 0.0, 0.0));
        }
        let Some((i, u, lap)) = self.locate(s) else {
            return self.start.compose(&Pose2::new(s, 0.0, 0.0));
        };
        let p = self.segments[i].pose_at(&self.starts[i].0, u);
        if lap == 0.0 {
            return p;
        }
        // A lap that does not close exactly is repeated from where it ended.
        let lap_shift = self.end().compose(&self.start.inverse());
        let mut shifted = p;
        for _ in 0..(lap as i64).min(1000) {
            shifted = lap_shift.compose(&shifted);
        }
        shifted
    }

    /// Curvature (1/m) at arc length `s`.
    pub fn curvature_at(&self, s: f64) -> f64 {
        if s < 0.0 && !self.repeat {
            return 0.0;
        }
        self.locate(s).map_or(0.0, |(i, u, _)| self.segments[i].curvature_at(u))
    }

    /// A point offset from the course: `ahead_m` further along it and `left_m` to its left.
    /// This is where a member in formation should be when the leader is at `s`.
    pub fn offset_pose(&self, s: f64, ahead_m: f64, left_m: f64) -> Pose2 {
        self.pose_at(s + ahead_m).compose(&Pose2::new(0.0, left_m, 0.0))
    }

    /// Distance from a point to the course (its nearest sample at `step_m` spacing, refined).
    pub fn distance_to(&self, x_m: f64, y_m: f64, step_m: f64) -> f64 {
        let p = self.pose_at(self.nearest_s(x_m, y_m, (0.0, self.lap_length_m), step_m));
        (p.x_m - x_m).hypot(p.y_m - y_m)
    }

    /// The arc length in `within` (from, to) of the course point nearest to a point: the nearest
    /// of samples `step_m` apart, refined by golden-section search around it.
    pub fn nearest_s(&self, x_m: f64, y_m: f64, within: (f64, f64), step_m: f64) -> f64 {
        let d = |s: f64| {
            let p = self.pose_at(s);
            (p.x_m - x_m).hypot(p.y_m - y_m)
        };
        let (lo, hi) = within;
        let n = ((hi - lo) / step_m.max(1e-3)).ceil().max(1.0) as usize;
        let samples = (0..=n).map(|i| lo + (hi - lo) * i as f64 / n as f64);
        let best = samples.min_by(|a, b| d(*a).total_cmp(&d(*b))).unwrap_or(lo);
        let (mut a, mut b) = (best - step_m, best + step_m);
        for _ in 0..40 {
            let (m1, m2) = (a + 0.382 * (b - a), a + 0.618 * (b - a));
            if d(m1) < d(m2) {
                b = m2;
            } else {
                a = m1;
            }
        }
        0.5 * (a + b)
    }

    /// Heading change over one lap (2π for a closed loop driven counter-clockwise).
    pub fn total_turn_rad(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| match *s {
                Segment::Line { .. } => 0.0,
                Segment::Arc { sweep_rad, .. } => sweep_rad,
                Segment::Curve { length_m, start_curvature, end_curvature } => {
                    0.5 * (start_curvature + end_curvature) * length_m
                }
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::angle::wrap_angle;
    use approx::assert_abs_diff_eq;
    use std::f64::consts::PI;

    fn stadium() -> Course {
        Course::new(
            Pose2::new(2.0, -1.25, 0.0),
            vec![
                Segment::Line { length_m: 1.0 },
                Segment::Arc { radius_m: 1.0, sweep_rad: PI / 6.0 },
                Segment::Arc { radius_m: 1.0, sweep_rad: -PI / 3.0 },
                Segment::Arc { radius_m: 1.0, sweep_rad: PI / 6.0 },
                Segment::Line { length_m: 1.0 },
                Segment::Arc { radius_m: 1.25, sweep_rad: PI },
                Segment::Line { length_m: 4.0 },
                Segment::Arc { radius_m: 1.25, sweep_rad: PI },
            ],
            true,
        )
    }

    #[test]
    fn the_paper_course_closes() {
        let c = stadium();
        let end = c.end();
        assert_abs_diff_eq!(end.x_m, 2.0, epsilon = 1e-9);
        assert_abs_diff_eq!(end.y_m, -1.25, epsilon = 1e-9);
        assert_abs_diff_eq!(wrap_angle(end.heading_rad), 0.0, epsilon = 1e-9);
        assert_abs_diff_eq!(c.lap_length_m(), 6.0 + 2.0 * PI / 3.0 + 2.5 * PI, epsilon = 1e-9);
        assert_abs_diff_eq!(c.total_turn_rad(), 2.0 * PI, epsilon = 1e-12);
        // The S-bend ends on the line it started on, 2 m further (4·r·sin 30°).
        let after_bend = c.pose_at(1.0 + 2.0 * PI / 3.0);
        assert_abs_diff_eq!(after_bend.x_m, 5.0, epsilon = 1e-9);
        assert_abs_diff_eq!(after_bend.y_m, -1.25, epsilon = 1e-9);
        // The top straight runs back at y = +1.25.
        let top = c.pose_at(c.lap_length_m() - 1.25 * PI - 2.0);
        assert_abs_diff_eq!(top.y_m, 1.25, epsilon = 1e-9);
        assert_abs_diff_eq!(top.x_m, 4.0, epsilon = 1e-9);
        // Repeating: one lap later the same place.
        let p = c.pose_at(3.3);
        let q = c.pose_at(3.3 + 2.0 * c.lap_length_m());
        assert_abs_diff_eq!(p.x_m, q.x_m, epsilon = 1e-9);
        assert_abs_diff_eq!(p.y_m, q.y_m, epsilon = 1e-9);
    }

    #[test]
    fn poses_are_continuous_and_curvature_matches_heading_rate() {
        let c = Course::new(
            Pose2::identity(),
            vec![
                Segment::Line { length_m: 1.0 },
                Segment::Curve { length_m: 2.0, start_curvature: 0.0, end_curvature: 1.0 },
                Segment::Arc { radius_m: 1.0, sweep_rad: 1.0 },
                Segment::Curve { length_m: 2.0, start_curvature: 1.0, end_curvature: 0.0 },
            ],
            false,
        );
        let h = 1e-4;
        let mut s = 0.0;
        while s < c.lap_length_m() - h {
            let (a, b) = (c.pose_at(s), c.pose_at(s + h));
            let step = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
            assert!((step - h).abs() < 1e-7, "speed along the course at {s}: {}", step / h);
            let rate = wrap_angle(b.heading_rad - a.heading_rad) / h;
            assert!((rate - c.curvature_at(s + h / 2.0)).abs() < 1e-3, "curvature at {s}");
            // direction of travel equals heading
            let dir = (b.y_m - a.y_m).atan2(b.x_m - a.x_m);
            assert!(wrap_angle(dir - a.heading_rad).abs() < 1e-3);
            s += 0.01;
        }
    }

    #[test]
    fn offsets_and_distance() {
        let c = stadium();
        let p = c.offset_pose(0.5, 0.5, 0.4);
        assert_abs_diff_eq!(p.x_m, 3.0, epsilon = 1e-9);
        assert_abs_diff_eq!(p.y_m, -0.85, epsilon = 1e-9);
        assert_abs_diff_eq!(c.distance_to(3.0, -0.85, 0.05), 0.4, epsilon = 1e-6);
        assert_abs_diff_eq!(c.distance_to(6.0, 0.0, 0.05), 1.25, epsilon = 1e-6);
        // Not repeating: behind the start the line extends straight back.
        let open = Course::new(Pose2::identity(), vec![Segment::Line { length_m: 1.0 }], false);
        assert_abs_diff_eq!(open.pose_at(-2.0).x_m, -2.0);
        assert_abs_diff_eq!(open.pose_at(5.0).x_m, 1.0);
    }
}
