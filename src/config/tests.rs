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
    assert_eq!(loaded, ["arcos-example.toml", "blockage.toml", "large.toml", "paper.toml"]);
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
    assert_eq!(names, ["blockage", "large", "paper"]);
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
