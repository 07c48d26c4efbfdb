//! Loading and rejection tests: every shipped file loads, and each kind of mistake is reported with
//! the source, the field and what to change.

use super::*;

fn paper() -> Config {
    Config::embedded_default().unwrap()
}

fn expect_problem(config: &Config, field: &str, words: &str) {
    let problems = config.problems();
    assert!(
        problems.iter().any(|p| p.field == field && p.message.contains(words)),
        "expected a problem at {field} mentioning {words:?}, got {problems:#?}"
    );
}

/// The text of the embedded default with one substring replaced (which must be there).
fn edited(from: &str, to: &str) -> String {
    assert!(EMBEDDED_DEFAULT.contains(from), "{from:?} not in paper.toml");
    EMBEDDED_DEFAULT.replacen(from, to, 1)
}

#[test]
fn every_shipped_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut loaded = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let config = Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(config.leader().is_some());
            loaded.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    loaded.sort();
    // (replay parameters live in config/replay/)
    assert_eq!(
        loaded,
        [
            "arcos-example.toml",
            "arcos-fleet-example.toml",
            "blockage.toml",
            "degraded-camera.toml",
            "large.toml",
            "paper.toml"
        ]
    );
}

#[test]
fn embedded_default_is_the_paper_experiment() {
    let c = paper();
    let from_file = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml")).unwrap();
    assert_eq!(c, from_file);
    let leader = c.leader().unwrap();
    assert_eq!(leader.platform, Platform::Pioneer3At);
    assert!(leader.laser.is_some() && leader.camera.is_some() && leader.ptz.is_some());
    let members = c.members();
    assert_eq!(members.len(), 3);
    assert!(members.iter().all(|m| m.platform == Platform::AmigoBot && m.sonar.is_some()));
    assert!(c.course.speed_mps <= 0.6);
    assert_eq!(c.landmarks.len(), 2);
    let spec = leader.laser.as_ref().unwrap().spec();
    assert_eq!(
        spec,
        crate::model::laser::LaserSpec { min_range_m: 0.05, ..crate::model::laser::LaserSpec::leuze_rod4() }
    );
    assert_eq!(members[0].sonar.as_ref().unwrap().spec(0.18).sonars.len(), 10);
    // member ids come sorted
    assert_eq!(members.iter().map(|m| m.id.as_str()).collect::<Vec<_>>(), ["amigo-1", "amigo-2", "amigo-3"]);
}

#[test]
fn unknown_key_names_the_key_and_the_line() {
    let text = edited("seed = 7", "seed = 7\nsede = 8");
    let err = Config::from_toml_str(&text, "my.toml").unwrap_err().to_string();
    assert!(err.starts_with("my.toml: "), "{err}");
    assert!(err.contains("sede") && err.contains("line"), "{err}");
}

#[test]
fn unknown_key_in_a_nested_table_is_rejected() {
    let text = edited("bearing_sigma_deg = 0.05", "bearing_sigma_deg = 0.05\nbearing_sigma_rad = 0.001");
    let err = Config::from_toml_str(&text, "my.toml").unwrap_err().to_string();
    assert!(err.contains("bearing_sigma_rad"), "{err}");
    let text =
        edited(r#"{ kind = "line", length_m = 1.0 }"#, r#"{ kind = "line", length_m = 1.0, lenght = 2 }"#);
    let err = Config::from_toml_str(&text, "my.toml").unwrap_err().to_string();
    assert!(err.contains("lenght"), "{err}");
    let text = edited(r#"kind = "line""#, r#"kind = "spiral""#);
    let err = Config::from_toml_str(&text, "my.toml").unwrap_err().to_string();
    assert!(err.contains("spiral"), "{err}");
}

#[test]
fn wrong_types_and_missing_sections_are_parse_errors() {
    let err = Config::from_toml_str(&edited("seed = 7", "seed = \"seven\""), "x").unwrap_err();
    assert!(matches!(err, ConfigError::Parse { .. }), "{err}");
    let err = Config::from_toml_str(&edited("[link]", "[links]"), "x").unwrap_err().to_string();
    assert!(err.contains("unknown field `links`"), "{err}");
    let err = Config::load(Path::new("/nonexistent/fleet.toml")).unwrap_err().to_string();
    assert!(err.contains("/nonexistent/fleet.toml") && err.contains("cannot read"), "{err}");
}

#[test]
fn negative_noise_is_rejected() {
    let mut c = paper();
    c.robots[1].odometer.wheel_speed_sigma_mps = -0.1;
    expect_problem(&c, "robots[1].odometer.wheel_speed_sigma_mps", "≥ 0");
    let mut c = paper();
    c.robots[0].laser.as_mut().unwrap().range_sigma_m = f64::NAN;
    expect_problem(&c, "robots[0].laser.range_sigma_m", "finite");
    let mut c = paper();
    c.robots[0].odometer.wheel_speed_sigma_mps = 0.0;
    c.robots[0].gyro.sigma_rad_s = 0.0;
    expect_problem(&c, "robots[0].odometer.wheel_speed_sigma_mps", "both be noiseless");
    // An observation's noise must be positive definite: no noiseless range or bearing.
    let mut c = paper();
    c.robots[0].laser.as_mut().unwrap().range_sigma_m = 0.0;
    expect_problem(&c, "robots[0].laser.range_sigma_m", "none would be fused");
    let mut c = paper();
    c.robots[0].camera.as_mut().unwrap().bearing_sigma_deg = 0.0;
    c.robots[0].ptz.as_mut().unwrap().pan_sigma_deg = 0.0;
    expect_problem(&c, "robots[0].camera.bearing_sigma_deg", "cannot both be 0");
    // One of the two noiseless is still a noisy bearing.
    let mut c = paper();
    c.robots[0].ptz.as_mut().unwrap().pan_sigma_deg = 0.0;
    assert!(c.problems().is_empty(), "{:?}", c.problems());
}

#[test]
fn missing_landmark_is_rejected() {
    let mut c = paper();
    c.landmarks.retain(|l| l.id != "B");
    expect_problem(&c, "world.frame_landmarks", "\"B\" is not defined");
    let mut c = paper();
    c.landmarks[1].x_m = 0.01;
    expect_problem(&c, "world.frame_landmarks", "at least");
    let mut c = paper();
    c.world.frame_landmarks = ["A".into(), "A".into()];
    expect_problem(&c, "world.frame_landmarks", "two different");
}

#[test]
fn duplicate_ids_are_rejected() {
    let mut c = paper();
    c.robots[3].id = "amigo-1".into();
    expect_problem(&c, "robots[3].id", "duplicate robot id \"amigo-1\" (also robots[1])");
    let mut c = paper();
    c.landmarks[1].id = "A".into();
    expect_problem(&c, "landmarks[1].id", "duplicate landmark id");
    let mut c = paper();
    c.robots[2].id = "bad id!".into();
    expect_problem(&c, "robots[2].id", "not a valid id");
}

#[test]
fn non_psd_covariance_is_rejected() {
    let mut c = paper();
    c.filter.ekf_process_noise_per_s = [[1e-6, 1.0, 0.0], [1.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]];
    expect_problem(&c, "filter.ekf_process_noise_per_s", "positive semi-definite");
    let mut c = paper();
    c.filter.ekf_process_noise_per_s[0][1] = 1e-7; // asymmetric
    expect_problem(&c, "filter.ekf_process_noise_per_s", "symmetric");
}

#[test]
fn roles_and_sensors_are_checked() {
    let mut c = paper();
    c.robots[1].role = Role::Leader;
    expect_problem(&c, "robots", "exactly one robot");
    let mut c = paper();
    c.robots[0].laser = None;
    expect_problem(&c, "robots[0].laser", "the leader needs");
    let mut c = paper();
    c.robots[2].target = None;
    expect_problem(&c, "robots[2].target", "coloured column");
    let mut c = paper();
    c.robots[0].laser.as_mut().unwrap().beams = 100;
    expect_problem(&c, "robots[0].laser.beams", "span");
    let mut c = paper();
    c.robots[0].camera.as_mut().unwrap().intrinsics.cx_px = 1000.0;
    expect_problem(&c, "robots[0].camera.intrinsics.cx_px", "between");
}

#[test]
fn course_link_clock_and_api_are_checked() {
    let mut c = paper();
    c.course.speed_mps = 0.9;
    expect_problem(&c, "course.speed_mps", "faster than robots[0]");
    let mut c = paper();
    c.course.segments.push(SegmentConfig::Arc { radius_m: -1.0, sweep_deg: 0.0 });
    let n = c.course.segments.len() - 1;
    expect_problem(&c, &format!("course.segments[{n}].radius_m"), "> 0");
    expect_problem(&c, &format!("course.segments[{n}].sweep_deg"), "use a line");
    let mut c = paper();
    c.course.segments.clear();
    expect_problem(&c, "course.segments", "at least one");
    let mut c = paper();
    c.link.loss = 1.0;
    expect_problem(&c, "link.loss", "probability");
    let mut c = paper();
    c.clock_sync.keep_fraction = 0.0;
    expect_problem(&c, "clock_sync.keep_fraction", "(0, 1]");
    let mut c = paper();
    c.api.bind = "localhost".into();
    expect_problem(&c, "api.bind", "address:port");
    let mut c = paper();
    c.api.token = Some("short".into());
    expect_problem(&c, "api.token", "16 characters");
    let mut c = paper();
    (c.api.keep_missions, c.api.keep_recordings) = (0, 0);
    expect_problem(&c, "api.keep_missions", "at least 1");
    expect_problem(&c, "api.keep_recordings", "at least 1");
    let mut c = paper();
    c.filter.gate_probability = 1.0;
    expect_problem(&c, "filter.gate_probability", "probability");
}

#[test]
fn all_problems_are_reported_at_once() {
    let text = edited("duration_s = 120.0", "duration_s = -1.0").replacen("loss = 0.02", "loss = 2.0", 1);
    let err = Config::from_toml_str(&text, "fleet.toml").unwrap_err();
    let ConfigError::Invalid { origin, problems } = &err else { panic!("{err}") };
    assert_eq!(origin, "fleet.toml");
    assert_eq!(problems.len(), 2, "{problems:#?}");
    let msg = err.to_string();
    assert!(msg.contains("scenario.duration_s: must be > 0, got -1") && msg.contains("link.loss"), "{msg}");
}

#[test]
fn conversions_to_model_types() {
    let c = paper();
    let leader = c.leader().unwrap();
    let p = leader.proprio_params(&c.filter);
    assert_eq!((p.wheel_base_m, p.beta, p.gyro_sigma_rad_s), (0.4, 1.5, 0.005));
    assert!((leader.ptz.as_ref().unwrap().pan_unit().max_pan_rad - 170f64.to_radians()).abs() < 1e-12);
    assert_eq!(c.filter.ekf_process_noise()[(2, 2)], 1e-4);
    assert_eq!(c.course.start.pose(), Pose2::new(0.0, -1.25, 0.0));
}

#[test]
fn every_shipped_scenario_loads_under_its_file_name() {
    let shipped = Config::shipped().unwrap();
    let names: Vec<&str> = shipped.keys().map(String::as_str).collect();
    assert_eq!(names, ["blockage", "degraded-camera", "large", "paper"]);
    for (name, cfg) in &shipped {
        assert_eq!(&cfg.scenario.name, name, "config/{name}.toml names its scenario after its file");
    }
}

#[test]
fn an_arcos_robot_needs_a_tcp_address_and_a_known_platform() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arcos-example.toml"))
            .unwrap();
    let cfg = Config::from_toml_str(&text, "arcos-example").unwrap();
    let arcos = cfg.robots.iter().find_map(|r| r.arcos.as_ref()).unwrap();
    assert_eq!((arcos.address.as_str(), arcos.platform.as_str()), ("tcp://127.0.0.1:8101", "amigo"));
    let bad = text
        .replace("tcp://127.0.0.1:8101", "serial:///dev/ttyS0?speed=fast")
        .replace("platform = \"amigo\", latency_ms = 20.0", "platform = \"roomba\", latency_ms = -1.0");
    let Err(ConfigError::Invalid { problems, .. }) = Config::from_toml_str(&bad, "bad") else {
        panic!("accepted")
    };
    let fields: Vec<&str> = problems.iter().map(|p| p.field.as_str()).collect();
    assert_eq!(
        fields,
        ["robots[1].arcos.address", "robots[1].arcos.platform", "robots[1].arcos.latency_ms"],
        "{problems:?}"
    );
}

#[test]
fn an_arcos_robot_must_be_the_platform_and_geometry_it_says() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arcos-example.toml"))
            .unwrap();
    // An AmigoBot's geometry (β·D 0.25 m) on a Pioneer 3-AT base.
    let bad = text.replace("platform = \"amigo\", latency_ms", "platform = \"p3at\", latency_ms");
    let c: Config = toml::from_str(&bad).unwrap();
    expect_problem(&c, "robots[1].platform", "is amigobot but its arcos.platform is p3at");
    expect_problem(&c, "robots[1].wheel_base_m", "β·D_RL = 0.250 m");
    // The right platform, a wheel base twice the AmigoBot's width.
    let bad = text.replacen("wheel_base_m = 0.25", "wheel_base_m = 0.6", 1);
    let c: Config = toml::from_str(&bad).unwrap();
    expect_problem(&c, "robots[1].wheel_base_m", "cannot be an ARCOS amigo");
    // The file as shipped passes: the problems above are the edits'.
    let good = Config::from_toml_str(&text, "arcos-example").unwrap();
    assert_eq!((good.robots[1].platform, good.robots[1].wheel_base_m), (Platform::AmigoBot, 0.25));
}

#[test]
fn devices_are_chosen_per_robot_by_name_or_by_table_and_checked() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arcos-example.toml"))
            .unwrap();
    let cfg = Config::from_toml_str(&text, "arcos-example").unwrap();
    // Defaults: the ARCOS base for a robot on ARCOS (odometer, sonar; no gyro), the simulator else.
    let (leader, on_arcos) = (&cfg.robots[0], &cfg.robots[1]);
    assert_eq!(on_arcos.device("odometer").driver, DeviceDriver::Arcos);
    assert_eq!(on_arcos.device("sonar").driver, DeviceDriver::Arcos);
    assert_eq!(on_arcos.device("gyro").driver, DeviceDriver::None);
    assert_eq!(leader.device("laser").driver, DeviceDriver::Sim);
    // Both spellings, on the member on ARCOS (which has a sonar, no camera).
    let member = "arcos = { address = \"tcp://127.0.0.1:8101\", platform = \"amigo\", latency_ms = 20.0 }";
    let with = |devices: &str| text.replacen(member, &format!("{member}\ndevices = {{ {devices} }}"), 1);
    let c = Config::from_toml_str(&with("gyro = \"sim\", sonar = { driver = \"none\" }"), "x").unwrap();
    assert_eq!(c.robots[1].device("gyro"), DeviceConfig::of(DeviceDriver::Sim));
    assert_eq!(c.robots[1].device("sonar").driver, DeviceDriver::None);
    assert_eq!(c.robots[1].device("odometer").driver, DeviceDriver::Arcos, "the others keep their defaults");
    // Mistakes: each named with its field.
    let c: Config = toml::from_str(&with(
        "odometer = \"scip\", camera = { driver = \"video\", address = \"0\" }, sonar = { driver = \"arcos\", model = \"evi-d70\" }",
    ))
    .unwrap();
    expect_problem(&c, "robots[1].devices.odometer", "cannot come from \"scip\": use one of sim, arcos");
    expect_problem(&c, "robots[1].devices.camera", "no [robots.camera] section");
    expect_problem(&c, "robots[1].devices.sonar.model", "only a visca device takes a model");
    // On the leader (simulated base): real devices would sense another world.
    let leader_line = "id = \"leader\"";
    let lead =
        |devices: &str| text.replacen(leader_line, &format!("{leader_line}\ndevices = {{ {devices} }}"), 1);
    let c: Config = toml::from_str(&lead(
        "laser = { driver = \"scip\" }, ptz = { driver = \"visca\", address = \"tcp://x:1\", model = \"evi-d99\" }, odometer = \"arcos\"",
    ))
    .unwrap();
    expect_problem(&c, "robots[0].devices.laser", "sense another world");
    expect_problem(&c, "robots[0].devices.laser.address", "a scip device needs an address");
    expect_problem(&c, "robots[0].devices.ptz.address", "must be udp://host:port");
    expect_problem(&c, "robots[0].devices.ptz.model", "must be one of evi-d30, evi-d70, evi-d100");
    expect_problem(&c, "robots[0].devices.odometer", "has none: add `arcos");
    // A simulator's in-band laser has a whole number of steps: the ROD4's 0.36° in 190° has not.
    let c: Config = toml::from_str(&with("laser = \"arcos\"").replacen(
        leader_line,
        &format!("{leader_line}\ndevices = {{ laser = \"arcos\" }}"),
        1,
    ))
    .unwrap();
    expect_problem(&c, "robots[0].devices.laser", "a step in hundredths of a degree that divides it");
    // An unknown driver or key is a parse error that says what is accepted.
    let e = Config::from_toml_str(&with("gyro = \"imu\""), "x").unwrap_err().to_string();
    assert!(e.contains("unknown variant `imu`") && e.contains("sim"), "{e}");
    let e =
        Config::from_toml_str(&with("gyro = { driver = \"sim\", port = 3 }"), "x").unwrap_err().to_string();
    assert!(e.contains("unknown field `port`"), "{e}");
}

#[test]
fn colours_the_detector_cannot_tell_apart_or_find_are_named_with_the_separation_needed() {
    // large.toml's former amigo-07: a dark cyan, the hue of landmark B's.
    let mut c = paper();
    c.robots[1].target.as_mut().unwrap().color_rgb = [0, 128, 128];
    expect_problem(
        &c,
        "robots[1].target.color_rgb",
        "landmark B's colour [0, 255, 255] (hue 90.0) and amigo-1's target [0, 128, 128] (hue 90.0) are 0.0 hue units apart; the detector needs ≥ 13.0 with image noise σ 3: choose colours further apart",
    );
    // Two members 10 units apart (outside each other's ±9 window, inside its rounding and noise).
    let mut c = paper();
    c.robots[2].target.as_mut().unwrap().color_rgb = [255, 85, 0];
    expect_problem(&c, "robots[2].target.color_rgb", "amigo-1's target [255, 0, 0] (hue 0.0) and amigo-2's target [255, 85, 0] (hue 10.0) are 10.0 hue units apart; the detector needs ≥ 11.5");
    // Across red's wrap at 0/180.
    c.robots[2].target.as_mut().unwrap().color_rgb = [255, 0, 17];
    expect_problem(&c, "robots[2].target.color_rgb", "(hue 178.0) are 2.0 hue units apart");
    // Far enough at σ 3, not at σ 12 (hue σ 2.0 for a saturated colour: 9 + 1 + 3·2.0 = 16).
    let mut c = paper();
    c.robots[2].target.as_mut().unwrap().color_rgb = [255, 119, 0]; // hue 14
    assert!(c.problems().is_empty(), "{:#?}", c.problems());
    c.robots[0].sim.image_noise_sigma = 12.0;
    expect_problem(
        &c,
        "robots[2].target.color_rgb",
        "are 14.0 hue units apart; the detector needs ≥ 16.0 with image noise σ 12",
    );
    // large.toml's former amigo-12: a pink the saturation floor rejects; a red too dark to find.
    let mut c = paper();
    c.robots[3].target.as_mut().unwrap().color_rgb = [255, 160, 160];
    expect_problem(&c, "robots[3].target.color_rgb", "the detector cannot find amigo-3's target [255, 160, 160] with image noise σ 3: its saturation 95 is below the detector's floor");
    c.robots[3].target.as_mut().unwrap().color_rgb = [0, 0, 75];
    expect_problem(
        &c,
        "robots[3].target.color_rgb",
        "its value (brightest channel) 75 is below the detector's floor of 70 + 3σ noise margin = 79",
    );
    // Landmarks are checked too, and so is the image noise's effect on a colour's own hue.
    let mut c = paper();
    c.landmarks[0].color_rgb = [0, 0, 200];
    expect_problem(
        &c,
        "robots[3].target.color_rgb",
        "landmark A's colour [0, 0, 200] (hue 120.0) and amigo-3's target [0, 0, 255] (hue 120.0)",
    );
    let mut c = paper();
    c.robots[0].sim.image_noise_sigma = 40.0;
    expect_problem(
        &c,
        "landmarks[0].color_rgb",
        "its hue scatters by ±20.0 units (3σ) under the image noise",
    );
}

#[test]
fn bodies_and_wheel_bases_must_fit_their_platform() {
    let mut c = paper();
    c.robots[1].body_radius_m = 0.5; // an AmigoBot the size of a Pioneer
    expect_problem(
        &c,
        "robots[1].body_radius_m",
        "0.5 m is not the body radius of platform amigobot, which (with what it carries) is 0.13–0.25 m",
    );
    let mut c = paper();
    c.robots[0].wheel_base_m = 0.2; // β·D = 0.3 m: an AmigoBot's base on the Pioneer
    expect_problem(
        &c,
        "robots[0].wheel_base_m",
        "β·D_RL = 0.300 m (beta 1.5 × wheel_base_m 0.2) cannot be platform pioneer-3at's",
    );
    let mut c = paper();
    c.robots[2].beta = 2.0; // β·D = 0.5 m on an AmigoBot
    expect_problem(
        &c,
        "robots[2].wheel_base_m",
        "cannot be platform amigobot's, whose effective wheel base is 0.18–0.35 m",
    );
    // A generic robot may be any size; the paper's robots pass as they are.
    c.robots[2].platform = Platform::Generic;
    c.robots[2].body_radius_m = 0.6;
    assert!(c.problems().is_empty(), "{:#?}", c.problems());
}

#[test]
fn a_leader_that_cannot_sight_a_frame_landmark_from_its_start_is_refused() {
    // The paper's start (0, −1.25) facing +x: A is 90° to the left, B ahead-left at 4.2 m.
    let mut c = paper();
    assert!(c.problems().is_empty(), "{:#?}", c.problems());
    // A camera that pans only ±20°: A (95° left of the camera) is out of its reach of ±53° (its
    // view is ±33° with the lens's barrel distortion), B (18°) is not.
    let ptz = c.robots[0].ptz.as_mut().unwrap();
    (ptz.min_pan_deg, ptz.max_pan_deg) = (-20.0, 20.0);
    let problems = c.problems();
    let about: Vec<&Problem> = problems.iter().filter(|p| p.field == "course.start").collect();
    assert_eq!(about.len(), 1, "{problems:#?}");
    assert!(
        about[0].message.contains("the leader cannot sight landmark A from its start pose (0, -1.25, 0°)"),
        "{}",
        about[0].message
    );
    assert!(about[0].message.contains("beyond its reach of -53°…53°"), "{}", about[0].message);
    // Facing away: neither is in reach; a laser with 3 m of range ranges A but not B.
    let mut c = paper();
    c.robots[0].ptz.as_mut().unwrap().max_pan_deg = 20.0;
    c.robots[0].ptz.as_mut().unwrap().min_pan_deg = -20.0;
    c.course.start.heading_deg = 180.0;
    c.robots[0].laser.as_mut().unwrap().max_range_m = 3.0;
    expect_problem(&c, "course.start", "cannot sight landmark A");
    expect_problem(&c, "course.start", "cannot sight landmark B");
    expect_problem(&c, "course.start", "it is 4.2 m from the laser, outside its 0.05–3 m range");
    // A narrow laser looking ahead: no range to A at 90°.
    let mut c = paper();
    let l = c.robots[0].laser.as_mut().unwrap();
    (l.fov_deg, l.beams) = (90.0, 251);
    expect_problem(&c, "course.start", "it is 90° off the laser's axis, outside its 90° view (no range)");
    // A robot's own start pose is the one checked, named by its field.
    let mut c = paper();
    c.robots[0].start = Some(PoseConfig { x_m: 40.0, y_m: 0.0, heading_deg: 0.0 });
    expect_problem(
        &c,
        "robots[0].start",
        "beyond the 37.0 m at which its 0.1 m column is still wide enough to measure",
    );
}

#[test]
fn every_shipped_scenario_passes_the_feasibility_checks() {
    // (every_shipped_config_loads validates each file; this names what would fail first)
    for (name, c) in Config::shipped().unwrap() {
        assert!(super::feasible::check(&c).is_empty(), "{name}: {:#?}", super::feasible::check(&c));
    }
}

#[test]
fn the_fleet_example_has_every_robot_on_arcos_in_the_scenarios_frame_and_says_what_simstat_frame_needs() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arcos-fleet-example.toml"),
    )
    .unwrap();
    let cfg = Config::from_toml_str(&text, "arcos-fleet-example").unwrap();
    let ports: Vec<&str> =
        cfg.robots.iter().filter_map(|r| r.arcos.as_ref()).map(|a| a.address.as_str()).collect();
    assert_eq!(
        ports,
        ["tcp://127.0.0.1:8101", "tcp://127.0.0.1:8102", "tcp://127.0.0.1:8103", "tcp://127.0.0.1:8104"]
    );
    assert!(cfg.robots.iter().all(|r| r
        .arcos
        .as_ref()
        .is_some_and(|a| a.simstat && a.simstat_frame == super::SimstatFrame::Scenario)));
    assert_eq!(cfg.leader().unwrap().device("laser").driver, DeviceDriver::Arcos);
    // A frame for SIMSTAT's poses without SIMSTAT is a mistake, named.
    let bad = text.replacen("simstat = true, simstat_frame", "simstat = false, simstat_frame", 1);
    let c: Config = toml::from_str(&bad).unwrap();
    expect_problem(&c, "robots[0].arcos.simstat_frame", "set simstat = true");
}
