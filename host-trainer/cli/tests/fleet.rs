//! Fleets through the CLI: a simulated fleet planned (bad units refused with their reasons),
//! its source phase trained once, its units run on a local pool and on a real one-node Slurm
//! cluster, each unit's blob byte for byte what a plain `train` + `export` gives.
//!
//! The Slurm test starts `munged`, `slurmctld` and `slurmd` itself (Debian's `slurm-wlm` and
//! `munge`, which `cargo xtask test` installs when missing) in a temporary folder and stops
//! them by pid; it is `#[ignore]`d for a plain `cargo test` and run by `cargo xtask test`.

mod common;
use common::cli;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Training options of every unit: the `tiny` preset, few steps (a test, not a benchmark).
const TRAIN: [&str; 4] = ["--preset", "tiny", "--steps", "30,15,6"];

/// `calib` with `args`, its exit code and outputs.
fn calib(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(args)
        .output()
        .expect("calib runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn ok(args: &[&str]) -> String {
    let (code, stdout, stderr) = calib(args);
    assert_eq!(code, 0, "calib {args:?}: {stdout}{stderr}");
    stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A simulated fleet of `n` short units in `dir/data`.
fn simulated(dir: &Path, n: usize) -> PathBuf {
    let data = dir.join("data");
    ok(&[
        "simulate",
        "--fleet",
        &n.to_string(),
        "--seed",
        "5",
        "--source-hours",
        "12",
        "--target-hours",
        "6",
        "--out",
        s(&data),
    ]);
    data
}

/// `fleet plan` of the simulated units (and `extra` targets) into `fleet`.
fn plan(data: &Path, fleet: &Path, extra: &[&Path]) -> String {
    plan_with(data, fleet, extra, &[])
}

/// `fleet plan` as [`plan`], with `options` of the plan itself.
fn plan_with(data: &Path, fleet: &Path, extra: &[&Path], options: &[&str]) -> String {
    let glob = format!("{}/U*.csv", data.display());
    let source = data.join("S.csv");
    let mut args = vec!["fleet", "plan", "--source", s(&source), "--targets", &glob];
    args.extend(extra.iter().map(|p| s(p)));
    args.extend(options);
    args.extend(["--out", s(fleet), "--"]);
    args.extend(TRAIN);
    let (code, stdout, stderr) = calib(&args);
    assert_eq!(code, 0, "{stdout}{stderr}");
    stderr
}

/// `fleet plan` of the simulated units, a pool of two workers and `fleet report`, into `fleet`.
fn reported(data: &Path, fleet: &Path) {
    plan(data, fleet, &[]);
    ok(&["fleet", "run", "--fleet", s(fleet), "--jobs", "2"]);
    ok(&["fleet", "report", "--fleet", s(fleet)]);
}

fn blob(fleet: &Path, unit: &str) -> Vec<u8> {
    std::fs::read(fleet.join("blobs").join(format!("{unit}.blob"))).unwrap()
}

/// `fleet run --json --jobs 2` over `fleet`: the pool's report.
fn pool(fleet: &Path) -> serde_json::Value {
    serde_json::from_str(&ok(&[
        "fleet",
        "run",
        "--json",
        "--fleet",
        s(fleet),
        "--jobs",
        "2",
    ]))
    .unwrap()
}

/// Chromium renders `page` headless, logging its network to `net_log`: the DOM it built.
fn rendered(page: &Path, net_log: &Path) -> String {
    let out = Command::new("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--dump-dom"])
        .arg(format!("--log-net-log={}", net_log.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium runs (cargo xtask test installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn a_fleet_is_planned_trained_once_at_the_source_run_on_a_pool_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), 3);
    let units = json(&data.join("units.json"));
    assert_eq!(units.as_array().unwrap().len(), 3);
    // Three bad units: a garbage cell, too few rows, no reference at all.
    let text = std::fs::read_to_string(data.join("U000.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let garbage = bad.join("garbage.csv");
    let mut cells: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    let fields: Vec<&str> = lines[50].split(',').collect();
    cells[50] = format!("{},oops,{}", fields[0], fields[2..].join(","));
    std::fs::write(&garbage, cells.join("\n")).unwrap();
    let short = bad.join("short.csv");
    std::fs::write(&short, lines[..12].join("\n")).unwrap();
    let unreferenced = bad.join("unreferenced.csv");
    let emptied: Vec<String> = lines
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<&str> = l.split(',').collect();
            if i > 0 {
                f[7] = "";
            }
            f.join(",")
        })
        .collect();
    std::fs::write(&unreferenced, emptied.join("\n")).unwrap();
    let fleet = dir.path().join("fleet");
    // Two pilot units search the grid during the source phase for all three.
    let stderr = plan_with(
        &data,
        &fleet,
        &[&garbage, &short, &unreferenced],
        &["--pilot", "2"],
    );
    let planned = json(&fleet.join("fleet.json"));
    assert_eq!(planned["units"].as_array().unwrap().len(), 3, "{stderr}");
    let refused = planned["refused"].as_array().unwrap();
    let reasons: Vec<&str> = refused
        .iter()
        .map(|r| r["message"].as_str().unwrap())
        .collect();
    assert_eq!(refused.len(), 3, "{reasons:?}");
    assert!(
        reasons[0].contains("\"oops\" is not a number"),
        "{reasons:?}"
    );
    assert!(reasons[1].contains("11 rows with inputs"), "{reasons:?}");
    assert!(reasons[2].contains("no referenced rows"), "{reasons:?}");
    // --strict refuses the plan instead; bad train options are refused at plan time.
    let strict = dir.path().join("strict");
    let (code, _, stderr) = calib(&[
        "fleet",
        "plan",
        "--source",
        s(&data.join("S.csv")),
        "--targets",
        s(&short),
        s(&data.join("U000.csv")),
        "--strict",
        "--out",
        s(&strict),
    ]);
    assert!(code == 2 && stderr.contains("--strict"), "{stderr}");
    let (code, _, stderr) = calib(&[
        "fleet",
        "plan",
        "--source",
        s(&data.join("S.csv")),
        "--targets",
        s(&data.join("U000.csv")),
        "--out",
        s(&strict),
        "--",
        "--preset",
        "huge",
    ]);
    assert!(
        code == 2 && stderr.contains("the train options"),
        "{stderr}"
    );
    // A unit task before the source phase: exit 2, saying what to run.
    let (code, stdout, _) = calib(&[
        "fleet",
        "run",
        "--json",
        "--fleet",
        s(&fleet),
        "--index",
        "0",
    ]);
    assert_eq!(code, 2, "{stdout}");
    assert!(stdout.contains("calib fleet source"), "{stdout}");
    ok(&["fleet", "source", "--fleet", s(&fleet)]);
    let pooled = pool(&fleet);
    assert_eq!(
        (pooled["ok"].as_u64(), pooled["skipped"].as_u64()),
        (Some(3), Some(0)),
        "{pooled}"
    );
    // The source phase was trained once: one cached model, and no unit trained phase 1.
    let cached = std::fs::read_dir(fleet.join("source/cache"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "bpk")
        })
        .count();
    assert_eq!(cached, 1);
    // The pilot trained units 0 and 1 over the whole grid and chose one cell for every unit.
    let source = json(&fleet.join("source/status.json"));
    let pilots: Vec<&str> = source["pilot"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["unit"].as_str().unwrap())
        .collect();
    assert_eq!(pilots, ["U000", "U001"], "{source}");
    assert_eq!(source["pilot"][0]["cells"].as_array().unwrap().len(), 4);
    let tuned: Vec<String> = source["tuned_args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        (tuned.len(), tuned[0].as_str()),
        (4, "--grid-align"),
        "{source}"
    );
    for id in ["U000", "U001", "U002"] {
        let run = json(&fleet.join("units").join(id).join("run/run.json"));
        let grid = &run["settings"]["grid_align"];
        assert_eq!(grid.as_array().map(Vec::len), Some(1), "{id}");
        assert_eq!(grid[0].as_f64(), tuned[1].parse().ok(), "{id}");
        let log = std::fs::read_to_string(fleet.join("units").join(id).join("run/train_log.jsonl"))
            .unwrap();
        assert!(
            !log.contains("\"phase\":1"),
            "{id} trained the source phase again"
        );
        assert!(log.contains("\"phase\":2"), "{id}: {log}");
    }
    // A rerun with the same inputs does nothing.
    let again = pool(&fleet);
    assert_eq!(again["skipped"].as_u64(), Some(3), "{again}");
    let report: serde_json::Value =
        serde_json::from_str(&ok(&["fleet", "report", "--json", "--fleet", s(&fleet)])).unwrap();
    assert_eq!(
        (report["ok"].as_u64(), report["refused_at_plan"].as_u64()),
        (Some(3), Some(3))
    );
    let csv = std::fs::read_to_string(fleet.join("fleet.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    // The page lists the units refused at plan among those to look at, with their reasons.
    let html = std::fs::read_to_string(fleet.join("report.html")).unwrap();
    assert!(html.contains("Units to look at ("), "{html}");
    assert!(html.contains("garbage.csv") && html.contains("&quot;oops&quot; is not a number"));
    let manifest = json(&fleet.join("blobs/manifest.json"));
    assert_eq!(manifest.as_array().unwrap().len(), 3);
    // What the fleet ships for a unit is what a plain train + export gives, byte for byte.
    let run = dir.path().join("plain");
    let (source, target) = (data.join("S.csv"), data.join("U001.csv"));
    let mut args = vec![
        "train",
        "--source",
        s(&source),
        "--target",
        s(&target),
        "--out",
        s(&run),
    ];
    args.extend(TRAIN);
    args.extend(tuned.iter().map(String::as_str));
    ok(&args);
    let plain = dir.path().join("plain.blob");
    common::export(&run, &plain);
    assert_eq!(std::fs::read(&plain).unwrap(), blob(&fleet, "U001"));
    let (ran, _, stderr) = cli(&["fleet", "run", "--fleet", s(&fleet), "--index", "7"]);
    assert!(!ran && stderr.contains("there is no unit 7"), "{stderr}");
}

#[test]
fn a_pool_killed_mid_unit_continues_on_a_rerun_to_the_same_blobs() {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), 2);
    let fleet = dir.path().join("fleet");
    plan(&data, &fleet, &[]);
    ok(&["fleet", "source", "--fleet", s(&fleet)]);
    // The pool and its unit tasks in a process group of their own, killed (SIGKILL, no
    // chance to clean up) once a unit is at work.
    let mut running = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(["fleet", "run", "--fleet", s(&fleet), "--jobs", "2"])
        .process_group(0)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let work = fleet.join("units/U000/work");
    let started = Instant::now();
    while !work.join("run").exists() && started.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let group = format!("-{}", running.id());
    Command::new("kill")
        .args(["-KILL", "--", &group])
        .status()
        .unwrap();
    let _ = running.wait();
    assert!(work.exists(), "killed while U000 was at work");
    assert!(!fleet.join("units/U000/status.json").exists());
    // The rerun removes what the kill left and finishes both units, as an uninterrupted
    // fleet would.
    let done = pool(&fleet);
    assert_eq!(done["ok"].as_u64(), Some(2), "{done}");
    assert!(!work.exists());
    let clean = dir.path().join("clean");
    plan(&data, &clean, &[]);
    ok(&["fleet", "run", "--fleet", s(&clean), "--jobs", "2"]);
    for id in ["U000", "U001"] {
        let a = std::fs::read(fleet.join("units").join(id).join("model.blob")).unwrap();
        let b = std::fs::read(clean.join("units").join(id).join("model.blob")).unwrap();
        assert_eq!(a, b, "{id}");
    }
}

/// A one-node Slurm cluster in a temporary folder, stopped (by pid) when dropped.
struct Cluster {
    dir: tempfile::TempDir,
}

impl Cluster {
    fn conf(&self) -> PathBuf {
        self.dir.path().join("slurm.conf")
    }

    fn start() -> Cluster {
        for tool in ["munged", "slurmctld", "slurmd", "sbatch"] {
            assert!(
                Command::new("sh")
                    .args(["-c", &format!("command -v {tool}")])
                    .output()
                    .unwrap()
                    .status
                    .success(),
                "{tool} is missing: `cargo xtask test` installs slurm-wlm and munge"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_path_buf();
        for sub in ["state", "spool"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        let host = String::from_utf8(Command::new("hostname").output().unwrap().stdout).unwrap();
        let host = host.trim();
        let p = |name: &str| d.join(name).display().to_string();
        let conf = format!(
            "ClusterName=calibtest\nSlurmctldHost={host}\nAuthType=auth/munge\nAuthInfo=socket={}\nCredType=cred/munge\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
             SlurmUser=root\nSlurmdUser=root\nReturnToService=2\nStateSaveLocation={}\nSlurmdSpoolDir={}\n\
             SlurmctldPidFile={}\nSlurmdPidFile={}\nSlurmctldLogFile={}\nSlurmdLogFile={}\nSlurmctldPort=16917\nSlurmdPort=16918\n\
             MpiDefault=none\nJobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
             NodeName={host} CPUs=2 RealMemory=2000 State=UNKNOWN\nPartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            p("munge.sock"),
            p("state"),
            p("spool"),
            p("slurmctld.pid"),
            p("slurmd.pid"),
            p("slurmctld.log"),
            p("slurmd.log")
        );
        std::fs::write(d.join("slurm.conf"), conf).unwrap();
        let run = |cmd: &str, args: &[String]| {
            let out = Command::new(cmd)
                .args(args)
                .env("SLURM_CONF", d.join("slurm.conf"))
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{cmd}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        };
        // The cluster's own munge key (the daemons and sbatch share it through the socket).
        let mut key = vec![0u8; 1024];
        std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom").unwrap(), &mut key)
            .unwrap();
        let key_file = d.join("munge.key");
        std::fs::write(&key_file, &key).unwrap();
        std::fs::set_permissions(
            &key_file,
            std::os::unix::fs::PermissionsExt::from_mode(0o600),
        )
        .unwrap();
        run(
            "munged",
            &[
                "--force".into(),
                format!("--socket={}", p("munge.sock")),
                format!("--pid-file={}", p("munged.pid")),
                format!("--log-file={}", p("munged.log")),
                format!("--seed-file={}", p("munged.seed")),
                format!("--key-file={}", p("munge.key")),
            ],
        );
        let cluster = Cluster { dir };
        let conf = cluster.conf().display().to_string();
        run("slurmctld", &["-f".into(), conf.clone()]);
        run("slurmd", &["-f".into(), conf]);
        let started = Instant::now();
        while !cluster
            .command("sinfo", &["-h", "-o", "%T"])
            .contains("idle")
        {
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "the node never came up: {}",
                cluster.command("sinfo", &[])
            );
            std::thread::sleep(Duration::from_millis(500));
        }
        cluster
    }

    fn command(&self, cmd: &str, args: &[&str]) -> String {
        let out = Command::new(cmd)
            .args(args)
            .env("SLURM_CONF", self.conf())
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `calib` with the cluster's configuration.
    fn calib(&self, args: &[&str]) -> String {
        let out = Command::new(env!("CARGO_BIN_EXE_calib"))
            .args(args)
            .env("SLURM_CONF", self.conf())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "calib {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Waits until no job is queued or running.
    fn drain(&self) {
        let started = Instant::now();
        while !self.command("squeue", &["-h"]).trim().is_empty() {
            assert!(
                started.elapsed() < Duration::from_secs(600),
                "jobs still queued: {}",
                self.command("squeue", &[])
            );
            std::thread::sleep(Duration::from_secs(1));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for pid in ["slurmd.pid", "slurmctld.pid", "munged.pid"] {
            if let Ok(p) = std::fs::read_to_string(self.dir.path().join(pid)) {
                let _ = Command::new("kill").arg(p.trim()).status();
            }
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[test]
#[ignore = "starts a real Slurm cluster: run by `cargo xtask test`"]
fn a_slurm_array_ships_the_local_pools_blobs_and_a_cancelled_task_resubmits() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), 6);
    let local = dir.path().join("local");
    reported(&data, &local);
    let cluster = Cluster::start();
    let fleet = dir.path().join("slurm-fleet");
    plan(&data, &fleet, &[]);
    let submitted: serde_json::Value = serde_json::from_str(&cluster.calib(&[
        "fleet",
        "slurm",
        "--json",
        "--fleet",
        s(&fleet),
        "--submit",
        "--max-running",
        "2",
        "--time",
        "10:00",
    ]))
    .unwrap();
    let array = submitted["array_job"].as_str().unwrap().to_string();
    assert!(submitted["source_job"].is_string(), "{submitted}");
    // Task 3 cancelled while it waits for the source job.
    cluster.command("scancel", &[&format!("{array}_3")]);
    cluster.drain();
    let report = json(&fleet.join("report.json"));
    assert_eq!(
        (report["ok"].as_u64(), report["not_run"].as_u64()),
        (Some(5), Some(1)),
        "{report}"
    );
    let again: serde_json::Value = serde_json::from_str(&cluster.calib(&[
        "fleet",
        "slurm",
        "--json",
        "--fleet",
        s(&fleet),
        "--submit",
        "--only-failed",
    ]))
    .unwrap();
    assert_eq!(again["array"].as_str(), Some("3%16"), "{again}");
    assert!(
        again["source_job"].is_null(),
        "the source phase is done: {again}"
    );
    cluster.drain();
    let report = json(&fleet.join("report.json"));
    assert_eq!(report["ok"].as_u64(), Some(6), "{report}");
    for i in 0..6 {
        let id = format!("U{i:03}");
        assert_eq!(
            blob(&fleet, &id),
            blob(&local, &id),
            "{id}: Slurm and the local pool differ"
        );
    }
    let log = std::fs::read_to_string(fleet.join("slurm/logs/unit-3.log")).unwrap();
    assert!(log.contains("U003 ok"), "{log}");
}

#[test]
fn the_kubernetes_manifests_are_jobs_the_api_types_read_back_unchanged() {
    use k8s_openapi::api::batch::v1::Job;
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), 3);
    let fleet = dir.path().join("My_Fleet");
    plan(&data, &fleet, &[]);
    ok(&[
        "fleet",
        "k8s",
        "--fleet",
        s(&fleet),
        "--image",
        "registry.example/calib:1",
        "--volume-claim",
        "calib-data",
        "--parallelism",
        "2",
    ]);
    let mount = std::fs::canonicalize(&fleet).unwrap().display().to_string();
    let mut jobs = Vec::new();
    for name in ["source-job.json", "units-job.json"] {
        let text = std::fs::read_to_string(fleet.join("k8s").join(name)).unwrap();
        let written: serde_json::Value = serde_json::from_str(&text).unwrap();
        let job: Job = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        // Every field is one the API knows: the typed Job serialises back to the same document.
        assert_eq!(serde_json::to_value(&job).unwrap(), written, "{name}");
        jobs.push(job);
    }
    let units = jobs[1].spec.as_ref().unwrap();
    assert_eq!(jobs[1].metadata.name.as_deref(), Some("my-fleet-units"));
    assert_eq!(units.completion_mode.as_deref(), Some("Indexed"));
    assert_eq!(
        (
            units.completions,
            units.parallelism,
            units.backoff_limit_per_index
        ),
        (Some(3), Some(2), Some(1))
    );
    let pod = units.template.spec.as_ref().unwrap();
    let container = &pod.containers[0];
    let args = container.args.as_ref().unwrap();
    assert_eq!(args[..4], ["fleet", "run", "--fleet", mount.as_str()]);
    assert_eq!(args[5], "$(CALIB_UNIT_INDEX)");
    let env = container.env.as_ref().unwrap();
    assert!(
        env.iter()
            .any(|e| e.name == "CALIB_UNIT_INDEX" && e.value_from.is_some())
    );
    assert_eq!(
        container.volume_mounts.as_ref().unwrap()[0].mount_path,
        mount
    );
    let claim = pod.volumes.as_ref().unwrap()[0]
        .persistent_volume_claim
        .as_ref()
        .unwrap();
    assert_eq!(claim.claim_name, "calib-data");
    let source = jobs[0]
        .spec
        .as_ref()
        .unwrap()
        .template
        .spec
        .as_ref()
        .unwrap();
    assert_eq!(
        source.containers[0].args.as_ref().unwrap()[..2],
        ["fleet", "source"]
    );
}

#[test]
#[ignore = "needs Chromium: run by `cargo xtask test`"]
fn the_report_page_renders_in_headless_chromium_with_every_figure_and_fetches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulated(dir.path(), 2);
    let fleet = dir.path().join("fleet");
    reported(&data, &fleet);
    let page = fleet.join("report.html");
    let html = std::fs::read_to_string(&page).unwrap();
    // Self-contained: no script, stylesheet, image or frame from anywhere; the only URL is
    // SVG's namespace.
    for tag in ["<script", "<link", "<img", "<iframe", "src=", "url("] {
        assert!(!html.contains(tag), "report.html has {tag}");
    }
    let urls = html.matches("http").count();
    assert_eq!(
        urls,
        html.matches("http://www.w3.org/2000/svg").count(),
        "an external URL"
    );
    // Rendered: the DOM Chromium builds holds every figure and both units' rows.
    let net_log = dir.path().join("net.json");
    let dom = rendered(&page, &net_log);
    for figure in ["id=\"ratio\"", "id=\"ships\"", "id=\"coverage\""] {
        assert!(
            dom.contains(figure),
            "{figure} missing from the rendered page"
        );
    }
    assert_eq!(dom.matches("<svg").count(), 3);
    assert!(dom.contains("U000") && dom.contains("U001"));
    assert_eq!(
        dom.matches("<circle").count(),
        4,
        "one dot per unit in each dot plot"
    );
    // Nothing requested by the page while rendering: in Chromium's network log, a request
    // the page makes has the page's origin as its initiator ("null" for a file), the
    // browser's own (updates, time) "not an origin". Checked to catch an <img> from http.
    assert!(
        page_requests(&net_log).is_empty(),
        "{:?}",
        page_requests(&net_log)
    );
    let probe = dir.path().join("probe.html");
    std::fs::write(&probe, "<img src=\"http://example.invalid/x.png\">").unwrap();
    rendered(&probe, &net_log);
    assert_eq!(page_requests(&net_log), ["http://example.invalid/x.png"]);
}

/// The http(s) URLs a page requested, from a Chromium network log (one written by a
/// browser that was stopped may lack its closing brackets).
fn page_requests(net_log: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(net_log).unwrap();
    let log: serde_json::Value = serde_json::from_str(&text)
        .or_else(|_| serde_json::from_str(&format!("{}]}}", text.trim_end().trim_end_matches(','))))
        .expect("a network log");
    let mut urls: Vec<String> = log["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| &e["params"])
        .filter(|p| p["initiator"].is_string() && p["initiator"] != "not an origin")
        .filter_map(|p| p["url"].as_str())
        .filter(|u| u.starts_with("http://") || u.starts_with("https://"))
        .map(str::to_string)
        .collect();
    urls.dedup();
    urls
}
