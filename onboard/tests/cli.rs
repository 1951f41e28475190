//! The `onboard` binary as a user runs it.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

use std::process::Command;

fn onboard() -> Command {
    Command::new(env!("CARGO_BIN_EXE_onboard"))
}

/// Runs `c` (`what` names it in a failure) and returns its output, which must be a success.
fn succeeded(c: &mut Command, what: &str) -> std::process::Output {
    let out = c.output().expect(what);
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("onboard-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

#[test]
fn simulate_then_eval_json_prints_one_object_with_the_paper_windows() {
    let csv = tmp("hd.csv");
    succeeded(
        onboard()
            .args([
                "simulate",
                "--scenario",
                "high-dynamic",
                "--seed",
                "2",
                "--out",
            ])
            .arg(&csv),
        "run simulate",
    );
    let out = succeeded(
        onboard().arg("eval").arg(&csv).args([
            "--estimator",
            "aukf-rbf",
            "--estimator",
            "ukf",
            "--json",
        ]),
        "run eval",
    );
    let stdout = String::from_utf8(out.stdout).expect("utf8");
    let v: serde_json::Value =
        serde_json::from_str(stdout.trim()).expect("exactly one JSON object");
    assert_eq!(v["samples"], 10001);
    let ests = v["estimators"].as_array().expect("array");
    assert_eq!(ests.len(), 2);
    assert_eq!(ests[0]["name"], "aukf-rbf");
    for w in ["whole", "gps_normal", "gps_outage"] {
        let rms = ests[0]["windows"][w]["roll_rms_deg"]
            .as_f64()
            .expect("number");
        assert!(rms > 0.0 && rms < 2.0, "{w}: {rms}");
    }
    // The outage window of the scenario is 40–50 s at 100 Hz.
    assert_eq!(ests[0]["windows"]["gps_outage"]["samples"], 1000);
    assert!(ests[0]["windows"].get("movement").is_none());
}

/// `simulate --ideal`: the scenario's motion with a sensor without error, so that `eval` shows
/// the estimator's own error (hand-held with GPS, yaw 0.004° against 0.48° with the default
/// sensor, seed 1); with `--uncalibrated` it is refused.
#[test]
fn an_ideal_sensor_is_simulated_on_request() {
    let yaw_of = |extra: &[&str], name: &str| {
        let csv = tmp(name);
        succeeded(
            onboard()
                .args(["simulate", "--scenario", "low-dynamic", "--seed", "1"])
                .args(extra)
                .arg("--out")
                .arg(&csv),
            "run simulate",
        );
        let out = succeeded(
            onboard()
                .arg("eval")
                .arg(&csv)
                .args(["--estimator", "aukf-rbf", "--json"]),
            "run eval",
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
        v["estimators"][0]["windows"]["whole"]["yaw_rms_deg"]
            .as_f64()
            .expect("number")
    };
    let (ideal, default) = (
        yaw_of(&["--ideal"], "ideal.csv"),
        yaw_of(&[], "default.csv"),
    );
    assert!(ideal < 0.03, "ideal sensor: yaw {ideal:.3}°");
    assert!(default > 0.1, "default sensor: yaw {default:.3}°");
    let out = onboard()
        .args(["simulate", "--ideal", "--uncalibrated", "--out"])
        .arg(tmp("both.csv"))
        .output()
        .expect("run simulate");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be used with"));
}

#[test]
fn a_bad_row_is_a_clear_error_naming_file_line_and_column() {
    let csv = tmp("bad.csv");
    std::fs::write(&csv, "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2\n0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,x1,-9.8\n").expect("write");
    let out = onboard().arg("eval").arg(&csv).output().expect("run eval");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.csv: line 3, column \"acc_y_m_s2\": expected a number, got \"x1\""),
        "{err}"
    );
}

/// What `onboard run` says about sources it cannot use, before it touches the network.
#[test]
fn bad_sources_are_clear_errors_that_list_the_forms() {
    for (args, says) in [
        (
            vec!["--source", "mavlink:udp:0.0.0.0:14550"],
            "unknown MAVLink transport \"udp\"",
        ),
        (
            vec!["--source", "ubx:/dev/ttyUSB0"],
            "expected ubx:PATH:BAUD",
        ),
        (
            vec!["--source", "ubx:/dev/ttyUSB0:115200"],
            "no source gives IMU samples",
        ),
        (
            vec![
                "--source",
                "sim:high-dynamic",
                "--source",
                "nmea:/dev/ttyUSB1:9600",
            ],
            "cannot be combined",
        ),
        (
            vec!["--source", "sim:high-dynamic", "--speed", "0"],
            "\"0\" is not a positive number",
        ),
        (
            vec!["--source", "sim:high-dynamic", "--max-seconds", "nan"],
            "is not a positive number of seconds",
        ),
    ] {
        let out = onboard()
            .arg("run")
            .args(&args)
            .args(["--vehicle", "v"])
            .output()
            .expect("run");
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    let out = onboard()
        .args(["run", "--source", "iio", "--vehicle", "v"])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("mavlink:udpin:HOST:PORT") && err.contains("iio:SYSFS_DIR"),
        "the forms are listed: {err}"
    );
}

/// `capture` of a replayed source writes the sensor CSV format that `eval` reads back.
#[test]
fn capture_of_a_simulated_run_reads_back_as_the_same_samples() {
    let csv = tmp("capture.csv");
    let _ = std::fs::remove_file(&csv);
    let out = succeeded(
        onboard()
            .args([
                "capture",
                "--source",
                "sim:high-dynamic:4",
                "--seconds",
                "3",
                "--json",
                "--out",
            ])
            .arg(&csv),
        "capture",
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary");
    assert_eq!(v["progress"]["imu_samples"], 301, "{v}");
    assert_eq!(v["progress"]["gps_epochs"], 31, "{v}");
    let rec = onboard::csvio::read_csv(&csv).expect("read back");
    let sim = onboard::source::collect_rows(
        &onboard::source::spec::parse("sim:high-dynamic:4").unwrap(),
        None,
    )
    .unwrap();
    assert_eq!(rec.rows.len(), 301);
    for (a, b) in rec.rows.iter().zip(&sim.rows) {
        assert_eq!(
            a.sample, b.sample,
            "capture writes the samples as they came"
        );
    }
    // A second capture to the same file is refused without --force.
    let again = onboard()
        .args(["capture", "--source", "sim:high-dynamic:4", "--out"])
        .arg(&csv)
        .output()
        .expect("capture");
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("give --force"));
}

/// `calibrate delay` on a simulated run whose IMU lags by 20 ms: the delay in its JSON, a
/// `[timing]` section in the file beside the sections already there, the plot beside it; `eval`
/// with that file says it applies the delay, and without it says the IMU lags the reference. A
/// run without a reference is refused by name.
#[test]
fn calibrate_delay_writes_the_timing_section_and_eval_applies_it() {
    let scenario = tmp("delayed.toml");
    std::fs::write(
        &scenario,
        "motion = \"hand-held\"\nduration_s = 40.0\ngps_outages_s = []\nspin_steps = []\n\
         [sensor]\nimu_delay_s = 0.02\n",
    )
    .expect("scenario");
    let cal = tmp("delay-cal.toml");
    std::fs::write(&cal, "[gyro]\nbias_deg_s = [0.0, 0.0, 0.0]\n").expect("cal");
    let out = onboard()
        .args(["calibrate", "delay"])
        .arg(format!("sim:{}:2", scenario.display()))
        .arg("--out")
        .arg(&cal)
        .arg("--json")
        .output()
        .expect("run calibrate");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).expect("utf8").trim()).expect("json");
    let ms = v["delay_ms"].as_f64().expect("delay_ms");
    assert!((ms - 20.0).abs() < 0.3, "{ms} ms");
    assert!(stderr.contains("IMU delay"), "{stderr}");
    let text = std::fs::read_to_string(&cal).expect("cal written");
    assert!(
        text.contains("[timing]") && text.contains("[gyro]"),
        "{text}"
    );
    let png = tmp("delay-cal-delay.png");
    assert!(std::fs::metadata(&png).expect("plot").len() > 1000);
    // eval with that file applies the delay; without it, says the IMU lags the reference.
    let eval_says = |calibration: Option<&std::path::Path>, what: &str| {
        let mut c = onboard();
        c.arg("eval").arg(format!("sim:{}:2", scenario.display()));
        if let Some(p) = calibration {
            c.arg("--calibration").arg(p);
        }
        let out = c
            .args(["--estimator", "ukf", "--json"])
            .output()
            .expect("run eval");
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{stderr}");
        assert!(
            stderr.contains(&format!("{what} 19.")) || stderr.contains(&format!("{what} 20.")),
            "{stderr}"
        );
    };
    eval_says(Some(&cal), "IMU delay");
    eval_says(None, "the IMU lags the reference by");
    // Bad input: a run without a reference attitude.
    let csv = tmp("noref.csv");
    std::fs::write(
        &csv,
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2\n\
         0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n",
    )
    .expect("csv");
    let out = onboard()
        .args(["calibrate", "delay"])
        .arg(&csv)
        .arg("--out")
        .arg(tmp("noref-cal.toml"))
        .output()
        .expect("run calibrate");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no reference attitude"), "{stderr}");
    assert!(stderr.contains("noref.csv"), "{stderr}");
}

/// `--estimator NAME:CONFIG.toml` runs that estimator with its own configuration, reported as
/// `NAME:STEM`, and the calibration file's sections hold for it as for the others; `compare`
/// pairs such settings with the first estimator.
#[test]
fn an_estimator_with_its_own_configuration_is_labelled_and_calibrated_alike() {
    let same = tmp("same.toml");
    std::fs::write(&same, "# every default\n").expect("write");
    let no_course = tmp("no-course.toml");
    std::fs::write(&no_course, "[course]\nenabled = false\n").expect("write");
    let cal = tmp("delay.toml");
    std::fs::write(&cal, "[timing]\nimu_delay_s = 0.01\n").expect("write");
    let eval = |calibrated: bool, estimators: &[&std::path::Path]| {
        let mut c = onboard();
        c.args(["eval", "sim:high-dynamic:3", "--json", "--estimator", "ukf"]);
        for e in estimators {
            c.arg("--estimator").arg(format!("ukf:{}", e.display()));
        }
        if calibrated {
            c.arg("--calibration").arg(&cal);
        }
        let out = succeeded(&mut c, "run eval");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
        v["estimators"].as_array().expect("array").clone()
    };
    let ests = eval(true, &[&same, &no_course]);
    let names: Vec<&str> = ests.iter().map(|e| e["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["ukf", "ukf:same", "ukf:no-course"]);
    // The defaults from a file are the defaults, the IMU delay applied to both.
    assert_eq!(ests[0]["windows"], ests[1]["windows"]);
    let yaw = |e: &serde_json::Value| e["windows"]["whole"]["yaw_rms_deg"].as_f64().unwrap();
    assert_ne!(
        yaw(&ests[0]),
        yaw(&ests[2]),
        "the course setting changed nothing"
    );
    // Without the calibration the same file's estimator gives other figures: the delay was
    // applied to it above.
    let plain = eval(false, &[&same]);
    assert_eq!(plain[0]["windows"], plain[1]["windows"]);
    assert_ne!(plain[1]["windows"], ests[1]["windows"]);

    let out = succeeded(
        onboard()
            .args(["compare", "--scenario", "high-dynamic", "--seeds", "1-2"])
            .args(["--estimator", "ukf", "--estimator"])
            .arg(format!("ukf:{}", no_course.display()))
            .arg("--json"),
        "run compare",
    );
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON array");
    assert_eq!(rows[1]["estimator"], "ukf:no-course");
    assert_eq!(rows[1]["paired"]["baseline"], "ukf");
    assert!(rows[0]["paired"].is_null());

    let out = onboard()
        .args(["eval", "sim:high-dynamic:3", "--estimator", "ukf:"])
        .output()
        .expect("run eval");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("expected a configuration file after the ':'"),
        "{err}"
    );
}
