//! The registry of task kinds: every kind a schedule slot can run — the runtime's own (PD
//! loop, stand and learned policies, HSV and truth perception, camera, command schedule,
//! monitor, video, MCAP, Go2 remote), the shipped example (`target_filter`) and the caller's
//! (eval's referee, a user's estimator) — is one entry `{ports, build}` here. `default.toml`
//! names each slot's kind in `[graph.tasks.<slot>] kind`; the in-process run, `--isolate`
//! children and eval all build their tasks by walking the resolved graph through this
//! registry, so a combination the graph allows runs the same everywhere.
//!
//! A kind's `build` runs on the thread that sets the run up and takes what it needs from the
//! run ([`BuildContext`]: config, seed, the slot's `params`, the run's one-of resources such
//! as the robot); it returns the [`Job`] that builds the task from its ports on the task's
//! own thread.
//!
//! ```
//! use doggy_app::kinds::Registry;
//! let kinds = Registry::builtin();
//! assert!(kinds.get("pd").is_some());
//! assert!(kinds.names().contains(&"truth_perception"));
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use doggy_bus::{Ports, TaskPorts};
use doggy_graph::Graph;
use doggy_sched::TaskError;

use crate::config::RuntimeConfig;
use crate::wiring::UserTask;

/// Builds a task from its ports, on the task's own thread.
pub type Job = Box<dyn FnOnce(&Ports) -> Result<Box<dyn UserTask>, TaskError> + Send>;

/// How a kind turns the run's resources into a [`Job`].
pub type Build = Arc<dyn Fn(&mut BuildContext) -> Result<Job> + Send + Sync>;

/// The camera of a simulated run: the model, its state snapshots and the camera's name.
pub type CameraParts = (
    Arc<doggy_mujoco::Model>,
    doggy_mujoco::SnapshotReader,
    String,
);

/// What `--record` asks of the `mcap` kind, and `--foxglove` of the `foxglove` kind.
pub struct RecordPlan {
    /// The MCAP file, or the live view's address.
    pub to: doggy_record::Destination,
    /// Backend name, for the file's metadata.
    pub backend: &'static str,
    /// The simulator's ground truth is on the bus (transforms from it).
    pub truth: bool,
    /// Lockstep: the writer is waited for (a lossless recording).
    pub lockstep: bool,
}

/// The run's one-of resources, each taken by the kind that needs it. A process that lacks
/// one (an `--isolate` child has no robot) fails that kind's build with a clear error.
#[derive(Default)]
pub struct RunParts {
    /// The robot, for the PD loop.
    pub hal: Option<Box<dyn doggy_hal::RobotHal>>,
    /// The simulated camera, for the camera task.
    pub camera: Option<CameraParts>,
    /// The chase view's model and snapshots, for the video.
    pub chase: Option<crate::video::recorder::ChaseParts>,
    /// The simulated camera's field of view, for truth perception.
    pub camera_fov: Option<doggy_sensor_model::CameraFov>,
    /// The Go2's remote, for the `go2_remote` task.
    pub go2_remote: Option<Arc<doggy_go2::RemoteCommand>>,
    /// The operator commands of the run, for the command schedule.
    pub commands: Option<doggy_operator::CommandSchedule>,
    /// `--policy`: the learned policy's spec.
    pub policy_spec: Option<doggy_policy::PolicySpec>,
    /// The policy period the PD loop's target watchdog counts in, ns.
    pub policy_period_ns: u64,
    /// `--record-video`: the video file.
    pub video: Option<PathBuf>,
    /// `--record`: the MCAP recording.
    pub record: Option<RecordPlan>,
    /// `--foxglove`: the live view.
    pub live: Option<RecordPlan>,
}

/// What a kind's build may read and take.
pub struct BuildContext<'a> {
    /// The schedule slot the task fills.
    pub slot: &'a str,
    /// Its core (the MCAP writer's thread goes beside it).
    pub core: usize,
    /// Its `[graph.tasks.<slot>.params]`.
    pub params: &'a toml::Table,
    /// The run's configuration.
    pub config: &'a RuntimeConfig,
    /// The run's seed.
    pub seed: u64,
    /// The run's resolved graph.
    pub graph: &'a Graph,
    /// The run's one-of resources.
    pub parts: &'a mut RunParts,
}

/// A one-of resource slot `slot`'s kind needs, or which process lacks it.
fn need<T>(slot: &str, what: Option<T>, name: &str) -> Result<T> {
    what.ok_or_else(|| {
        anyhow!(
            "slot `{slot}`: this kind needs {name}, which this process does not have (the runtime's own process has the robot and the simulator; an --isolate child has neither)"
        )
    })
}

/// A task kind: its ports (for the graph) and how to build it.
#[derive(Clone)]
pub struct Kind {
    /// What it reads and writes.
    pub ports: TaskPorts,
    /// How to build it.
    pub build: Build,
}

/// Every task kind a run can use, by name. Its [`Default`] is [`Registry::builtin`].
#[derive(Clone)]
pub struct Registry(BTreeMap<String, Kind>);

impl Default for Registry {
    fn default() -> Self {
        Self::builtin()
    }
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.0.keys()).finish()
    }
}

/// A job that builds `T` (a concrete task) and hands it over boxed.
fn job<T: UserTask + 'static>(
    build: impl FnOnce(&Ports) -> Result<T, TaskError> + Send + 'static,
) -> Job {
    Box::new(move |ports| Ok(Box::new(build(ports)?) as Box<dyn UserTask>))
}

impl Registry {
    /// The runtime's own kinds and the shipped example (`target_filter`).
    pub fn builtin() -> Self {
        let mut r = Self(BTreeMap::new());
        r.insert("pd", doggy_pd::PdTask::PORTS, |cx| {
            let hal = need(cx.slot, cx.parts.hal.take(), "the robot")?;
            let (pd, safety) = (cx.config.pd.clone(), cx.config.safety.clone());
            let period = cx.parts.policy_period_ns;
            Ok(job(move |p| {
                doggy_pd::PdTask::with_safety(p, hal, &pd, &safety, period)
            }))
        });
        r.insert("stand", doggy_stand::StandTask::PORTS, |cx| {
            let stand = cx.config.stand.clone();
            Ok(job(move |p| doggy_stand::StandTask::new(p, &stand)))
        });
        r.insert("learned_policy", doggy_policy::PolicyTask::PORTS, |cx| {
            let spec = cx.parts.policy_spec.clone();
            let spec = need(cx.slot, spec, "a policy spec (--policy)")?;
            Ok(job(move |p| doggy_policy::PolicyTask::new(p, &spec)))
        });
        r.insert(
            "hsv_detector",
            doggy_perception::PerceptionTask::PORTS,
            |cx| {
                let cfg = cx.config.perception.clone();
                Ok(job(move |p| {
                    doggy_perception::PerceptionTask::with_config(p, &cfg)
                }))
            },
        );
        r.insert(
            "truth_perception",
            doggy_truth_perception::TruthPerceptionTask::PORTS,
            |cx| {
                let fov = need(cx.slot, cx.parts.camera_fov, "the simulator's camera model")?;
                let (truth, seed) = (cx.config.truth_perception.clone(), cx.seed);
                Ok(job(move |p| {
                    doggy_truth_perception::TruthPerceptionTask::new(p, &truth, fov, seed)
                }))
            },
        );
        r.insert("camera", doggy_camera::CameraTask::PORTS, |cx| {
            let (model, snapshots, name) = need(cx.slot, cx.parts.camera.take(), "the simulator")?;
            let (cfg, seed) = (cx.config.camera.clone(), cx.seed);
            Ok(job(move |p| {
                let camera =
                    doggy_mujoco_render::SimCamera::new(model, snapshots, &name, &cfg, seed)
                        .map_err(|e| TaskError::new(format!("camera: {e}")))?;
                doggy_camera::CameraTask::new(p, Box::new(camera))
            }))
        });
        // A RealSense as the run's camera (`[graph.tasks.camera] kind = "realsense"`): the
        // robot's D435i, or `[realsense] recording`, on the camera slot's schedule.
        r.insert("realsense", doggy_camera::CameraTask::PORTS, |cx| {
            let cfg = cx.config.realsense.clone();
            Ok(job(move |p| {
                let camera = doggy_camera_drivers::realsense::RealSense::open(
                    &cfg,
                    cfg.recording.as_deref(),
                    doggy_sched::realtime::monotonic_ns,
                )
                .map_err(|e| TaskError::new(format!("camera: {e}")))?;
                doggy_camera::CameraTask::new(p, Box::new(camera))
            }))
        });
        // A V4L2 camera as the run's camera (`[graph.tasks.camera] kind = "v4l2"`, `[v4l2]
        // device`): any UVC camera, on the camera slot's schedule.
        r.insert("v4l2", doggy_camera::CameraTask::PORTS, |cx| {
            let cfg = cx.config.v4l2.clone();
            Ok(job(move |p| {
                let camera = doggy_camera_drivers::v4l2::V4l2RunCamera::open(
                    &cfg,
                    doggy_sched::realtime::monotonic_ns,
                )
                .map_err(|e| TaskError::new(format!("camera: {e}")))?;
                doggy_camera::CameraTask::new(p, Box::new(camera))
            }))
        });
        r.insert(
            "command_schedule",
            doggy_operator::CommandTask::PORTS,
            |cx| {
                let commands = need(cx.slot, cx.parts.commands.take(), "the operator commands")?;
                Ok(job(move |p| doggy_operator::CommandTask::new(p, commands)))
            },
        );
        r.insert("monitor", doggy_monitor::MonitorTask::PORTS, |cx| {
            let (watch, perception) = (cx.config.robot.clone(), cx.config.perception.clone());
            Ok(job(move |p| {
                doggy_monitor::MonitorTask::new(p, &watch, &perception)
            }))
        });
        r.insert("video", crate::video::recorder::RecorderTask::PORTS, |cx| {
            let path = need(
                cx.slot,
                cx.parts.video.take(),
                "a video file (--record-video)",
            )?;
            let (video, chase) = (cx.config.video.clone(), cx.parts.chase.take());
            Ok(job(move |p| {
                crate::video::recorder::RecorderTask::new(p, &path, &video, chase)
            }))
        });
        r.insert("go2_remote", crate::go2::RemoteCommandTask::PORTS, |cx| {
            let share = need(cx.slot, cx.parts.go2_remote.take(), "the Go2's remote")?;
            Ok(job(move |p| crate::go2::RemoteCommandTask::new(p, share)))
        });
        r.insert(crate::mcap::TASK, doggy_record::RecordTask::PORTS, |cx| {
            let plan = need(cx.slot, cx.parts.record.take(), "an MCAP file (--record)")?;
            Ok(crate::mcap::job(
                plan, cx.slot, cx.config, cx.core, cx.graph,
            ))
        });
        r.insert(
            crate::mcap::LIVE_TASK,
            doggy_record::RecordTask::PORTS,
            |cx| {
                let plan = need(
                    cx.slot,
                    cx.parts.live.take(),
                    "a live-view address (--foxglove)",
                )?;
                Ok(crate::mcap::job(
                    plan, cx.slot, cx.config, cx.core, cx.graph,
                ))
            },
        );
        r.register(
            doggy_target_filter::KIND,
            doggy_target_filter::TargetFilterTask::PORTS,
            |ports, params| {
                Ok(Box::new(doggy_target_filter::TargetFilterTask::new(
                    ports, params,
                )?))
            },
        );
        r
    }

    fn insert(
        &mut self,
        name: &str,
        ports: TaskPorts,
        build: impl Fn(&mut BuildContext) -> Result<Job> + Send + Sync + 'static,
    ) {
        self.0.insert(
            name.to_string(),
            Kind {
                ports,
                build: Arc::new(build),
            },
        );
    }

    /// Add (or replace) kind `name` whose task needs only its ports and its
    /// `[graph.tasks.<slot>.params]`: a user's task, eval's referee.
    pub fn register(
        &mut self,
        name: &str,
        ports: TaskPorts,
        build: impl Fn(&Ports, &toml::Table) -> Result<Box<dyn UserTask>, TaskError>
            + Send
            + Sync
            + 'static,
    ) {
        let build = Arc::new(build);
        self.insert(name, ports, move |cx| {
            let (build, params) = (build.clone(), cx.params.clone());
            Ok(Box::new(move |ports: &Ports| build(ports, &params)) as Job)
        });
    }

    /// Kind `name`.
    pub fn get(&self, name: &str) -> Option<&Kind> {
        self.0.get(name)
    }

    /// Every kind's name, for errors.
    pub fn names(&self) -> Vec<&str> {
        self.0.keys().map(String::as_str).collect()
    }

    /// The job of the task in slot `cx.slot`, which runs `kind`.
    pub fn job(&self, kind: &str, cx: &mut BuildContext) -> Result<Job> {
        let k = self.get(kind).ok_or_else(|| {
            anyhow!(
                "slot `{}` runs kind `{kind}`, which this build does not have (kinds: {})",
                cx.slot,
                self.names().join(", ")
            )
        })?;
        (k.build)(cx).with_context(|| format!("task `{}` ({kind})", cx.slot))
    }
}
