//! Where a scene's task objects are: the points, regions and surfaces the reward terms, the
//! success criteria and the task observation refer to, from the scene description (world
//! frame, Z-up, m).

use g1_model::mjcf::{Scene, Task};

/// A task's object geometry in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// The scene it was taken from.
    pub scene: Scene,
    /// Kick pad centre and half-extents (x thickness, y width, z height), m.
    pub pad_center_m: [f64; 3],
    /// Kick pad half-extents, m.
    pub pad_half_size_m: [f64; 3],
    /// Ball radius, m.
    pub ball_radius_m: f64,
    /// Goal mouth centre at mid height (the `goal_center` site), m.
    pub goal_center_m: [f64; 3],
    /// Centre of the goal region (a box behind the mouth), m.
    pub goal_region_center_m: [f64; 3],
    /// Goal region half-extents (depth, half width, half height), m.
    pub goal_half_size_m: [f64; 3],
    /// Landing region centre on the floor, m.
    pub landing_center_m: [f64; 3],
    /// Landing region half-extents in x and y, m.
    pub landing_half_size_m: [f64; 2],
    /// Centre of the box's top face, m.
    pub box_top_center_m: [f64; 3],
    /// Box half-extents, m.
    pub box_half_size_m: [f64; 3],
    /// Centre of the hand patch's top face, m.
    pub patch_top_center_m: [f64; 3],
    /// Hand patch half-extents, m.
    pub patch_half_size_m: [f64; 3],
    /// Top of the log at its start and its end, m.
    pub log_start_top_m: [f64; 3],
    /// Top of the log at its end, m.
    pub log_end_top_m: [f64; 3],
    /// Log radius, m.
    pub log_radius_m: f64,
    /// Height of the log's axis, m.
    pub log_axis_z_m: f64,
}

impl Geometry {
    /// The geometry of a scene (fields of other tasks stay zero).
    pub fn of(scene: &Scene) -> Geometry {
        let mut g = Geometry {
            scene: *scene,
            pad_center_m: [0.0; 3],
            pad_half_size_m: [0.0; 3],
            ball_radius_m: 0.0,
            goal_center_m: [0.0; 3],
            goal_region_center_m: [0.0; 3],
            goal_half_size_m: [0.0; 3],
            landing_center_m: [0.0; 3],
            landing_half_size_m: [0.0; 2],
            box_top_center_m: [0.0; 3],
            box_half_size_m: [0.0; 3],
            patch_top_center_m: [0.0; 3],
            patch_half_size_m: [0.0; 3],
            log_start_top_m: [0.0; 3],
            log_end_top_m: [0.0; 3],
            log_radius_m: 0.0,
            log_axis_z_m: 0.0,
        };
        match scene {
            Scene::Flat => {}
            Scene::KickTarget(k) => {
                g.pad_center_m = k.pad_center_m;
                g.pad_half_size_m = k.pad_half_size_m;
            }
            Scene::Football(f) => {
                let (c, h) = (f.goal_center_m, f.goal_half_size_m);
                g.ball_radius_m = f.ball_radius_m;
                // As the scene generator places them: the region behind the mouth, the site at
                // the mouth at mid height.
                g.goal_center_m = [c[0], c[1], c[2] + h[2]];
                g.goal_region_center_m = [c[0] + h[0], c[1], c[2] + h[2]];
                g.goal_half_size_m = h;
            }
            Scene::Backflip(b) => {
                g.landing_center_m = b.landing_center_m;
                g.landing_half_size_m = b.landing_half_size_m;
            }
            Scene::BoxJump(b) => {
                let h = b.box_half_size_m;
                g.box_top_center_m = [b.box_center_xy_m[0], b.box_center_xy_m[1], 2.0 * h[2]];
                g.box_half_size_m = h;
            }
            Scene::Handstand(hs) => {
                let h = hs.patch_half_size_m;
                g.patch_top_center_m =
                    [hs.patch_center_xy_m[0], hs.patch_center_xy_m[1], 2.0 * h[2]];
                g.patch_half_size_m = h;
            }
            Scene::LogWalk(l) => {
                let z = l.axis_height_m.max(l.radius_m);
                let [sx, sy] = l.start_xy_m;
                g.log_axis_z_m = z;
                g.log_radius_m = l.radius_m;
                g.log_start_top_m = [sx, sy, z + l.radius_m];
                g.log_end_top_m = [sx + l.length_m, sy, z + l.radius_m];
            }
        }
        g
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.scene.task()
    }

    /// Height of the static support surface under `xy_m` ([`Scene::support_height_m`]).
    pub fn support_height_m(&self, xy_m: [f64; 2]) -> f64 {
        self.scene.support_height_m(xy_m)
    }

    /// Whether a world point lies inside the goal region (the box behind the mouth).
    pub fn in_goal(&self, p: &[f64; 3]) -> bool {
        let (c, h) = (self.goal_region_center_m, self.goal_half_size_m);
        (0..3).all(|i| (p[i] - c[i]).abs() <= h[i])
    }

    /// Whether a point's horizontal position lies inside the landing region.
    pub fn in_landing_region(&self, p: &[f64; 3]) -> bool {
        let (c, h) = (self.landing_center_m, self.landing_half_size_m);
        (p[0] - c[0]).abs() <= h[0] && (p[1] - c[1]).abs() <= h[1]
    }

    /// Unit vector along the log (start → end) and the log's length, m.
    pub fn log_axis(&self) -> ([f64; 3], f64) {
        let d = [
            self.log_end_top_m[0] - self.log_start_top_m[0],
            self.log_end_top_m[1] - self.log_start_top_m[1],
            0.0,
        ];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if len > 0.0 {
            ([d[0] / len, d[1] / len, 0.0], len)
        } else {
            ([1.0, 0.0, 0.0], 0.0)
        }
    }

    /// Distance of a point along the log's axis from the log's start, m (may be negative).
    pub fn along_log_m(&self, p: &[f64; 3]) -> f64 {
        let (u, _) = self.log_axis();
        (p[0] - self.log_start_top_m[0]) * u[0] + (p[1] - self.log_start_top_m[1]) * u[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_scenes_put_objects_where_the_generator_does() {
        let g = Geometry::of(&Scene::default_for(Task::Football));
        assert_eq!(g.goal_center_m, [4.0, 0.0, 0.5]);
        assert!(g.in_goal(&[4.3, 0.5, 0.2]) && !g.in_goal(&[3.9, 0.0, 0.2]));
        let g = Geometry::of(&Scene::default_for(Task::BoxJump));
        assert_eq!(g.box_top_center_m, [0.7, 0.0, 0.3]);
        let g = Geometry::of(&Scene::default_for(Task::LogWalk));
        assert_eq!(g.log_start_top_m, [0.3, 0.0, 0.2]);
        assert!((g.along_log_m(&[1.3, 0.05, 0.3]) - 1.0).abs() < 1e-12);
        let g = Geometry::of(&Scene::default_for(Task::Backflip));
        assert!(g.in_landing_region(&[-0.3, 0.3, 0.0]) && !g.in_landing_region(&[0.2, 0.0, 0.0]));
    }
}
