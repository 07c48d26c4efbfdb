//! The protocol's unit tests: the fact sheet's worked examples byte for byte, the parameter and
//! spec checks, and property tests of the decoder on arbitrary bytes and of encode → decode.

use std::collections::BTreeMap;

use proptest::prelude::*;

use super::codec::*;
use super::command::*;
use super::params::*;
use crate::model::laser::LaserSpec;

fn frames(bytes: &[u8]) -> (Vec<Result<Message, Dropped>>, DecodeStats) {
    let mut d = Decoder::default();
    d.push(bytes);
    let mut out = Vec::new();
    while let Some(f) = d.next_frame() {
        out.push(f);
    }
    (out, d.stats)
}

#[test]
fn checksums_and_encodings_of_the_fact_sheet() {
    assert_eq!(checksum(b"00"), b'P');
    assert_eq!(checksum(b"99"), b'b');
    assert_eq!(checksum(b"01"), b'Q');
    assert_eq!(checksum(b"0M"), b'm');
    assert_eq!(checksum(b"DMIN:20"), b'4');
    assert_eq!(checksum(b"SCAN:2400"), b'U');
    assert_eq!(encode(1234, 2), b"CB");
    assert_eq!(encode(5432, 3), b"1Dh");
    assert_eq!(encode(16_000_000, 4), b"m2@0");
    assert_eq!(decode(b"CB"), Some(1234));
    assert_eq!(decode(b"1Dh"), Some(5432));
    assert_eq!(decode(b"m2@0"), Some(16_000_000));
    assert_eq!(decode(b"4]J7"), Some(1_234_567));
    assert_eq!(decode(b"0\x7f"), None);
    // Saturation at the width's maximum.
    assert_eq!(encode(70_000, 2), encode(4095, 2));
    assert_eq!(decode(&encode(4095, 2)), Some(4095));
}

#[test]
fn the_worked_md_exchange_byte_for_byte() {
    let request = ScanRequest { kind: ScanKind::Md, start: 384, end: 387, cluster: 1, interval: 0, scans: 1 };
    assert_eq!(request.command().unwrap(), b"MD0384038701001\n");
    assert_eq!(request.values_per_scan(), 4);
    // The sensor's side.
    let ack = reply(b"MD0384038701001", b"00");
    assert_eq!(ack, b"MD0384038701001\n00P\n\n");
    let scan = scan_reply(b"MD0384038701000", b"99", 1_234_567, &[1000, 1234, 5432, 19], 3);
    assert_eq!(scan, b"MD0384038701000\n99b\n4]J7B\n0?X0CB1Dh00Cl\n\n");
    // The host's side, fed one byte at a time.
    let mut d = Decoder::default();
    let mut got = Vec::new();
    for b in ack.iter().chain(&scan) {
        d.push(&[*b]);
        while let Some(f) = d.next_frame() {
            got.push(f.unwrap());
        }
    }
    assert_eq!(got.len(), 2);
    assert_eq!(
        (got[0].echo.as_str(), got[0].status.as_str(), got[0].lines.len()),
        ("MD0384038701001", "00", 0)
    );
    let m = &got[1];
    assert_eq!((m.command(), m.status.as_str()), ("MD", "99"));
    assert_eq!(remaining_scans(&m.echo), Some(0));
    assert!(echo_matches(&m.echo, &request.line().unwrap()));
    let data = scan_data(m, 3).unwrap();
    assert_eq!(data, ScanData { timestamp_ms: 1_234_567, values: vec![1000, 1234, 5432, 19] });
    assert_eq!(d.stats, DecodeStats { messages: 2, ..DecodeStats::default() });
}

#[test]
fn a_value_straddling_two_lines_is_carried_over() {
    let scan = scan_reply(b"MD0000002101000", b"99", 0, &[1000; 22], 3);
    let text = String::from_utf8(scan.clone()).unwrap();
    let lines: Vec<&str> = text.split('\n').collect();
    assert_eq!(lines[3], format!("{}0{}", "0?X".repeat(21), "3"));
    assert_eq!(lines[4], "?XG");
    let (f, _) = frames(&scan);
    assert_eq!(scan_data(f[0].as_ref().unwrap(), 3).unwrap().values, vec![1000; 22]);
    // A full UTM-30LX scan: 50 full lines and one of 43 chars.
    let full = scan_reply(b"MD0000108001000", b"99", 0, &[1000; 1081], 3);
    let text = String::from_utf8(full).unwrap();
    let data: Vec<&str> = text.split('\n').skip(3).filter(|l| !l.is_empty()).collect();
    assert_eq!(data.len(), 51);
    assert_eq!(data.iter().filter(|l| l.len() == 65).count(), 50);
    assert_eq!(data[50].len(), 44);
}

#[test]
fn the_pp_capture_checksums_and_parameters() {
    let capture = "PP\n00P\nMODL:UTM-30LX-EW;I\nDMIN:23;7\nDMAX:60000;J\nARES:1440;^\nAMIN:0;?\nAMAX:1080;Z\nAFRT:540;0\nSCAN:2400;U\n\n";
    assert_eq!(key_value_reply(b"PP", &ScipModel::Utm30lx.params().key_values()), capture.as_bytes());
    let (f, stats) = frames(capture.as_bytes());
    assert_eq!(stats.messages, 1);
    let params = ScipParams::from_key_values(&f[0].as_ref().unwrap().key_values()).unwrap();
    assert_eq!(params, ScipModel::Utm30lx.params());
    assert!((params.step_angle_rad(0) + 135f64.to_radians()).abs() < 1e-12);
    assert!((params.step_angle_rad(1080) - 135f64.to_radians()).abs() < 1e-12);
    assert!((params.scan_period_s() - 0.025).abs() < 1e-12);
    // The `;` included (urg_library accepts it) and the UTM-30LX `II` `<-` bug are accepted too;
    // a wrong checksum is not.
    let included = format!("VV\n00P\nPROT:SCIP 2.0;{}\n\n", checksum(b"PROT:SCIP 2.0;") as char);
    let kv = |f: &[u8]| frames(f).0.remove(0).unwrap().key_values().into_iter().collect::<Vec<_>>();
    assert_eq!(kv(included.as_bytes()), [("PROT".to_owned(), "SCIP 2.0".to_owned())]);
    let arrow = format!("II\n00P\nSTAT:Stable<-x;{}\n\n", checksum(b"STAT:Stable") as char);
    assert_eq!(kv(arrow.as_bytes()), [("STAT".to_owned(), "Stable<-x".to_owned())]);
    let (f, stats) = frames(b"PP\n00P\nDMIN:23;8\n\n");
    assert_eq!(f[0].as_ref().unwrap_err().reason, DropReason::BadChecksum { line: 2 });
    assert_eq!(stats.bad_checksums, 1);
    // Parsed by key: SCIP 2.2's extra PROT line and a unit after a number do not matter.
    let mut kv: BTreeMap<String, String> = ScipModel::Urg04lx.params().key_values().into_iter().collect();
    kv.insert("PROT".into(), "SCIP 2.2".into());
    kv.insert("SCAN".into(), "600[rpm]".into());
    assert_eq!(ScipParams::from_key_values(&kv).unwrap(), ScipModel::Urg04lx.params());
    kv.remove("AFRT");
    assert_eq!(ScipParams::from_key_values(&kv), Err(ParamsError::Missing("AFRT")));
}

#[test]
fn scip11_and_bare_replies_and_errors() {
    let (f, _) = frames(b"SCIP2.0\n0\n\nQT\nE\n\nQT\n\nQT\n0Ee\n\nMD0000000101000\n0Mm\n\n");
    let statuses: Vec<&str> = f.iter().map(|m| m.as_ref().unwrap().status.as_str()).collect();
    assert_eq!(statuses, ["0", "E", "", "0E", "0M"]);
    assert_eq!(describe_status("0M"), "sensor unstable, scan skipped");
    assert_eq!(describe_status("55"), "hardware trouble (laser, motor)");
    assert_eq!(describe_status("0Q"), "command rejected");
}

#[test]
fn input_without_an_end_is_dropped_and_the_decoder_recovers() {
    let mut d = Decoder::default();
    d.push(&vec![b'A'; MAX_MESSAGE + 10]);
    let dropped = d.next_frame().unwrap().unwrap_err();
    assert_eq!(dropped.reason, DropReason::Malformed("no end of message"));
    assert!(d.pending() <= 1 && d.stats.skipped_bytes as usize >= MAX_MESSAGE);
    // Stray line feeds are skipped; the next message is whole.
    d.push(b"\n\n\nQT\n00P\n\n");
    let m = d.next_frame().unwrap().unwrap();
    assert_eq!((m.echo.as_str(), m.status.as_str()), ("QT", "00"));
    assert!(d.next_frame().is_none());
    // A status line of 4 chars, a non-printable echo, an empty data line: malformed.
    let (f, stats) = frames(b"QT\n00PP\n\nQ\x01\n00P\n\n");
    assert!(f.iter().all(|f| matches!(f, Err(Dropped { reason: DropReason::Malformed(_), .. }))));
    assert_eq!(stats.malformed, 2);
}

#[test]
fn scan_requests_build_and_parse_with_their_widths() {
    let md = ScanRequest { kind: ScanKind::Md, start: 44, end: 725, cluster: 1, interval: 0, scans: 0 };
    assert_eq!(md.line().unwrap(), "MD0044072501000");
    assert_eq!(ScanRequest::parse(ScanKind::Md, "0044072501000"), Ok(md));
    let gd = ScanRequest { kind: ScanKind::Gd, ..md };
    assert_eq!(gd.command().unwrap(), b"GD0044072501\n");
    assert_eq!(ScanRequest::parse(ScanKind::Gd, "0044072501"), Ok(gd));
    assert_eq!(ScanRequest { cluster: 100, ..md }.line().unwrap_err().field, "cluster count");
    assert_eq!(ScanRequest { scans: 100, ..md }.line().unwrap_err().digits, 2);
    assert_eq!(ScanRequest::parse(ScanKind::Md, "00440725"), Err("0C"));
    assert_eq!(ScanRequest::parse(ScanKind::Md, "00440725010000"), Err("0D"));
    assert_eq!(ScanRequest::parse(ScanKind::Md, "004x072501000"), Err("01"));
    assert_eq!(ScanRequest::parse(ScanKind::Md, "00440725010x0"), Err("07"));
    assert_eq!(ScanRequest { start: 10, end: 20, cluster: 3, ..md }.values_per_scan(), 4);
    assert_eq!(ScanRequest { start: 10, end: 9, ..md }.values_per_scan(), 0);
    assert_eq!(remaining_scans("MD0044072501012;tag"), Some(12));
}

fn spec(step_deg: f64, beams: usize, min_m: f64, max_m: f64) -> LaserSpec {
    LaserSpec {
        fov_rad: (beams as f64 - 1.0) * step_deg.to_radians(),
        step_rad: step_deg.to_radians(),
        beams,
        min_range_m: min_m,
        max_range_m: max_m,
        range_sigma_m: 0.01,
    }
}

#[test]
fn a_spec_fits_the_sensor_or_says_what_to_change() {
    let utm = ScipModel::Utm30lx.params();
    assert_eq!(
        utm.plan(&spec(0.25, 1081, 0.1, 30.0)),
        Ok(ScanPlan { start: 0, end: 1080, cluster: 1, beams: 1081 })
    );
    // 190° at 0.5°: 381 beams of 2 steps, centred on step 540.
    let plan = utm.plan(&spec(0.5, 381, 0.1, 30.0)).unwrap();
    assert_eq!((plan.start, plan.end, plan.cluster), (540 - 380, 540 + 380 + 1, 2));
    assert_eq!(plan.request().values_per_scan(), 381);
    // The URG-04LX's native step is 360/1024°.
    let urg = ScipModel::Urg04lx.params();
    let plan = urg.plan(&spec(360.0 / 1024.0, 681, 0.02, 5.6)).unwrap();
    assert_eq!((plan.start, plan.end), (44, 724));
    let refuse = |p: &ScipParams, s: LaserSpec| p.plan(&s).unwrap_err().to_string();
    let e = refuse(&urg, spec(0.352, 681, 0.02, 5.6));
    assert!(e.contains("step_deg 0.352") && e.contains("0.3515625"), "{e}");
    let e = refuse(&utm, spec(0.3, 541, 0.1, 30.0));
    assert!(e.contains("step_deg") && e.contains("0.25 or 0.5"), "{e}");
    let e = refuse(&utm, spec(0.25, 1080, 0.1, 30.0));
    assert!(e.contains("odd number of beams, e.g. 1079 or 1081"), "{e}");
    let e = refuse(&utm, spec(0.25, 1083, 0.1, 30.0));
    assert!(e.contains("set beams to at most 1081"), "{e}");
    let e = refuse(&urg, spec(360.0 / 1024.0, 683, 0.02, 5.6));
    assert!(e.contains("at most 681"), "{e}");
    let e = refuse(&utm, spec(0.25, 1081, 0.01, 30.0));
    assert!(e.contains("set min_range_m ≥ 0.023"), "{e}");
    let e = refuse(&ScipModel::Ust10lx.params(), spec(0.25, 1081, 0.1, 50.0));
    assert!(e.contains("set max_range_m ≤ 30"), "{e}");
    assert!(refuse(&utm, spec(0.25, 0, 0.1, 30.0)).contains("at least 1"));
    // Steps and fans a sensor cannot make at all.
    assert!(utm.plan(&spec(0.25 * 120.0, 3, 0.1, 30.0)).is_err());
    assert!(utm.plan(&spec(f64::NAN, 3, 0.1, 30.0)).is_err());
}

proptest! {
    #[test]
    fn any_bytes_never_panic_and_a_message_after_them_is_found(
        noise in proptest::collection::vec(any::<u8>(), 0..2000),
        values in proptest::collection::vec(0u32..262_144, 0..50),
    ) {
        let mut d = Decoder::default();
        d.push(&noise);
        let mut junk_frames = 0u64;
        while d.next_frame().is_some() { junk_frames += 1; }
        let message = scan_reply(b"MD0000004901000", b"99", 77, &values, 3);
        d.push(b"\n\n");
        d.push(&message);
        let mut last = None;
        while let Some(f) = d.next_frame() { junk_frames += 1; last = Some(f); }
        let last = last.unwrap().unwrap();
        prop_assert_eq!(scan_data(&last, 3).unwrap(), ScanData { timestamp_ms: 77, values });
        // Whatever the noise was (not only line feeds), it was counted.
        if noise.iter().any(|b| *b != b'\n') {
            let s = d.stats;
            prop_assert!(s.malformed + s.bad_checksums + s.skipped_bytes > 0 || junk_frames > 1, "{:?}", s);
        }
    }

    #[test]
    fn scip_shaped_noise_never_panics(
        noise in proptest::collection::vec(prop::sample::select(b"0?XbP9E;:\nMDPQ".to_vec()), 0..3000),
    ) {
        let mut d = Decoder::default();
        for chunk in noise.chunks(7) {
            d.push(chunk);
            while let Some(f) = d.next_frame() {
                if let Ok(m) = f { let _ = (scan_data(&m, 3), m.key_values(), m.timestamp_ms()); }
            }
        }
        prop_assert!(d.pending() <= MAX_MESSAGE + 7);
    }

    #[test]
    fn scans_round_trip_through_any_split(
        values in proptest::collection::vec(0u32..262_144, 0..1200),
        stamp in 0u32..(1 << 24),
        width in 2usize..=3,
        cut in 1usize..200,
    ) {
        let values: Vec<u32> = values.iter().map(|v| v & max_value(width)).collect();
        let bytes = scan_reply(b"MD0000119901000", b"99", stamp, &values, width);
        let mut d = Decoder::default();
        let mut got = Vec::new();
        for chunk in bytes.chunks(cut) {
            d.push(chunk);
            while let Some(f) = d.next_frame() { got.push(f); }
        }
        prop_assert_eq!(got.len(), 1);
        let m = got.pop().unwrap().unwrap();
        prop_assert_eq!(scan_data(&m, width).unwrap(), ScanData { timestamp_ms: stamp, values });
    }

    #[test]
    fn a_flipped_data_byte_is_caught(values in proptest::collection::vec(0u32..262_144, 1..300), at in any::<prop::sample::Index>()) {
        let mut bytes = scan_reply(b"MD0000029901000", b"99", 5, &values, 3);
        // A payload char of a data line (not a LF, not the echo/status/stamp lines) changed.
        let head = b"MD0000029901000\n99b\n".len() + 6;
        let positions: Vec<usize> = (head..bytes.len()).filter(|i| bytes[*i] != b'\n' && bytes.get(i + 1) != Some(&b'\n')).collect();
        let i = positions[at.index(positions.len())];
        bytes[i] = if bytes[i] == b'0' { b'1' } else { b'0' };
        let (f, stats) = frames(&bytes);
        let caught = matches!(f[0], Err(Dropped { reason: DropReason::BadChecksum { .. }, .. }));
        prop_assert!(caught);
        prop_assert_eq!(stats.bad_checksums, 1);
    }
}
