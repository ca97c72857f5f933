//! `calib fleet k8s`: the fleet as Kubernetes Jobs on a volume every pod mounts.
//!
//! Two manifests in `FLEET/k8s/` (JSON, which `kubectl apply -f` reads as it reads YAML): a
//! Job for the source phase, and an Indexed Job (`completionMode: Indexed`, one completion
//! per unit, `parallelism` at once, `backoffLimitPerIndex` retries per unit) whose pods run
//! `calib fleet run --index $(CALIB_UNIT_INDEX)`, the index the Job controller annotates each pod with. The claim is mounted at the fleet's own
//! absolute path, so the paths in `fleet.json` hold inside the pods: plan the fleet with its
//! source and unit files on that volume. Apply the units' Job after the source Job completed
//! (`kubectl wait --for=condition=complete job/<fleet>-source`); `calib fleet report` runs
//! anywhere the volume is mounted.

use std::path::{Path, PathBuf};

use host_trainer::fleet::Plan;
use serde::Serialize;
use serde_json::{Value, json};

use crate::error::{CliError, io};
use crate::output::Output;

/// `fleet k8s`'s options.
#[derive(clap::Args)]
pub struct K8sArgs {
    /// The fleet folder (on the claimed volume).
    #[arg(long)]
    fleet: PathBuf,
    /// Container image with `calib` on its PATH.
    #[arg(long)]
    image: String,
    /// PersistentVolumeClaim holding the fleet folder and its files.
    #[arg(long)]
    volume_claim: String,
    /// Pods running at once.
    #[arg(long, default_value_t = 4)]
    parallelism: u32,
    /// Retries of one unit before it counts as failed.
    #[arg(long, default_value_t = 1)]
    backoff_limit_per_index: u32,
    /// CPUs each pod requests (and limits its threads to).
    #[arg(long, default_value_t = 1)]
    cpus: u32,
}

/// A Kubernetes name from a folder name: lower case, `[a-z0-9-]`, at most 40 characters.
fn dns_name(fleet: &Path) -> String {
    let raw = fleet
        .file_name()
        .map_or_else(|| "fleet".into(), |f| f.to_string_lossy().to_lowercase());
    let mut name: String = raw
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    name.truncate(40);
    let name = name.trim_matches('-').to_string();
    if name.is_empty() {
        "fleet".into()
    } else {
        name
    }
}

/// The pod template running `args` with the claim mounted at `mount`.
fn pod(a: &K8sArgs, mount: &str, args: Vec<String>) -> Value {
    json!({
        "spec": {
            "restartPolicy": "Never",
            "containers": [{
                "name": "calib",
                "image": a.image,
                "command": ["calib"],
                "args": args,
                "env": [
                    {"name": "RAYON_NUM_THREADS", "value": a.cpus.to_string()},
                    // The pod's index, from the annotation the Indexed Job sets.
                    {"name": "CALIB_UNIT_INDEX", "valueFrom": {"fieldRef": {
                        "fieldPath": "metadata.annotations['batch.kubernetes.io/job-completion-index']"
                    }}},
                ],
                "resources": {"requests": {"cpu": a.cpus.to_string()}, "limits": {"cpu": a.cpus.to_string()}},
                "volumeMounts": [{"name": "fleet", "mountPath": mount}],
            }],
            "volumes": [{"name": "fleet", "persistentVolumeClaim": {"claimName": a.volume_claim}}],
        }
    })
}

/// The two manifests: the source Job and the units' Indexed Job.
pub fn manifests(a: &K8sArgs, fleet: &Path, units: usize) -> (Value, Value) {
    let name = dns_name(fleet);
    let mount = fleet.display().to_string();
    let source = json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": {"name": format!("{name}-source"), "labels": {"app": "calib-fleet", "fleet": name}},
        "spec": {
            "backoffLimit": a.backoff_limit_per_index,
            "template": pod(a, &mount, vec!["fleet".into(), "source".into(), "--fleet".into(), mount.clone()]),
        }
    });
    let run = vec![
        "fleet".into(),
        "run".into(),
        "--fleet".into(),
        mount.clone(),
        "--index".into(),
        "$(CALIB_UNIT_INDEX)".into(),
    ];
    let units = json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": {"name": format!("{name}-units"), "labels": {"app": "calib-fleet", "fleet": name}},
        "spec": {
            "completionMode": "Indexed",
            "completions": units,
            "parallelism": a.parallelism.max(1),
            "backoffLimitPerIndex": a.backoff_limit_per_index,
            "template": pod(a, &mount, run),
        }
    });
    (source, units)
}

/// What `fleet k8s` wrote.
#[derive(Serialize)]
struct Written {
    source_job: PathBuf,
    units_job: PathBuf,
    units: usize,
}

/// Writes `FLEET/k8s/source-job.json` and `FLEET/k8s/units-job.json`.
pub fn k8s(a: &K8sArgs, output: Output) -> Result<(), CliError> {
    let plan = Plan::load(&a.fleet)?;
    let fleet = std::fs::canonicalize(&a.fleet).map_err(io(&a.fleet))?;
    let (source, units) = manifests(a, &fleet, plan.units.len());
    let dir = fleet.join("k8s");
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let mut paths = Vec::new();
    for (name, value) in [("source-job.json", source), ("units-job.json", units)] {
        let path = dir.join(name);
        let text = serde_json::to_string_pretty(&value).unwrap_or_default();
        host_trainer::files::write_bytes(&path, text.as_bytes())?;
        paths.push(path);
    }
    let written = Written {
        source_job: paths[0].clone(),
        units_job: paths[1].clone(),
        units: plan.units.len(),
    };
    output.emit(&written, || {
        let name = dns_name(&fleet);
        println!(
            "wrote {} and {} ({} units); apply with:\n  kubectl apply -f {0}\n  kubectl wait --for=condition=complete job/{name}-source --timeout=1h\n  kubectl apply -f {1}",
            written.source_job.display(),
            written.units_job.display(),
            written.units
        );
    });
    Ok(())
}
