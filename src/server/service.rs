//! The gRPC handlers: unpack, call one `job` function, convert, map the error.

use std::pin::Pin;
use std::time::Duration;

use tokio_stream::{Stream, StreamExt, wrappers::ReceiverStream};
use tonic::{Request, Response, Status};

use crate::job::{self, JobError, JobState, Manager};
use crate::render;

use super::pb::{self, dojo_service_server::DojoService};
use super::{convert, status};

/// How long StopJob and PauseJob wait for a running job to checkpoint and end or pause before
/// they answer with the job still RUNNING (the stop or pause goes on).
const STOP_WAIT: Duration = Duration::from_secs(30);

/// The DojoService implementation over a job [`Manager`].
pub struct Api {
    manager: Manager,
    environments: Vec<pb::Environment>,
    algorithms: Vec<pb::Algorithm>,
}

impl Api {
    /// A service over `manager`; environment and algorithm listings are built once here.
    pub fn new(manager: Manager) -> Result<Api, JobError> {
        Ok(Api {
            manager,
            environments: convert::environments()?,
            algorithms: convert::algorithms(),
        })
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, JobError> + Send + 'static,
) -> Result<T, Status> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Status::internal(format!("worker task failed: {e}")))?
        .map_err(status)
}

type EventStream = Pin<Box<dyn Stream<Item = Result<pb::MetricEvent, Status>> + Send>>;

#[tonic::async_trait]
impl DojoService for Api {
    async fn start_job(
        &self,
        request: Request<pb::StartJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let r = request.into_inner();
        let spec = convert::spec_from_proto(r.spec).map_err(status)?;
        let request_id = (!r.request_id.is_empty()).then_some(r.request_id);
        let manager = self.manager.clone();
        let record = blocking(move || manager.submit(spec, request_id)).await?;
        Ok(Response::new(convert::job(&record)))
    }

    async fn get_job(
        &self,
        request: Request<pb::GetJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let id = job::parse_id(&request.into_inner().job_id, "job_id").map_err(status)?;
        let record = self.manager.get(id).map_err(status)?;
        Ok(Response::new(convert::job(&record)))
    }

    async fn list_jobs(
        &self,
        request: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let r = request.into_inner();
        let state = convert::state_filter(r.state).map_err(status)?;
        let limit = match r.page_size {
            0 => 50,
            n @ 1..=1000 => n as usize,
            n => {
                return Err(status(JobError::invalid(
                    "page_size",
                    format!("{n} is out of range; allowed: 0 (default 50) to 1000"),
                )));
            }
        };
        let before = if r.page_token.is_empty() {
            0
        } else {
            r.page_token
                .parse::<u64>()
                .ok()
                .filter(|&n| n > 0)
                .ok_or_else(|| {
                    status(JobError::invalid(
                        "page_token",
                        "not a token from a previous ListJobsResponse.next_page_token",
                    ))
                })?
        };
        let labels = r.labels.into_iter().collect();
        let (jobs, more) = self.manager.list(state, &labels, before, limit);
        let next_page_token = match (more, jobs.last()) {
            (true, Some(last)) => last.id.to_string(),
            _ => String::new(),
        };
        Ok(Response::new(pb::ListJobsResponse {
            jobs: jobs.iter().map(convert::job).collect(),
            next_page_token,
        }))
    }

    async fn stop_job(
        &self,
        request: Request<pb::StopJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let id = job::parse_id(&request.into_inner().job_id, "job_id").map_err(status)?;
        let manager = self.manager.clone();
        let record = blocking(move || manager.stop(id)).await?;
        let record = if record.state.is_terminal() {
            record
        } else {
            self.manager
                .wait_ended(id, STOP_WAIT)
                .await
                .map_err(status)?
        };
        Ok(Response::new(convert::job(&record)))
    }

    async fn pause_job(
        &self,
        request: Request<pb::PauseJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let id = job::parse_id(&request.into_inner().job_id, "job_id").map_err(status)?;
        let manager = self.manager.clone();
        let record = blocking(move || manager.pause(id)).await?;
        // Anything but PAUSED has its pause under way: a RUNNING job, and a PENDING one its
        // runner has taken from the queue but not yet started (restoring its checkpoint).
        let record = if record.state == JobState::Paused {
            record
        } else {
            self.manager
                .wait_settled(id, STOP_WAIT)
                .await
                .map_err(status)?
        };
        Ok(Response::new(convert::job(&record)))
    }

    async fn resume_job(
        &self,
        request: Request<pb::ResumeJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let id = job::parse_id(&request.into_inner().job_id, "job_id").map_err(status)?;
        let manager = self.manager.clone();
        let record = blocking(move || manager.resume(id)).await?;
        Ok(Response::new(convert::job(&record)))
    }

    async fn update_job(
        &self,
        request: Request<pb::UpdateJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let r = request.into_inner();
        let id = job::parse_id(&r.job_id, "job_id").map_err(status)?;
        let changes = convert::changes_from_proto(&r).map_err(status)?;
        let manager = self.manager.clone();
        let record = blocking(move || manager.update(id, &changes)).await?;
        Ok(Response::new(convert::job(&record)))
    }

    async fn list_checkpoints(
        &self,
        request: Request<pb::ListCheckpointsRequest>,
    ) -> Result<Response<pb::ListCheckpointsResponse>, Status> {
        let id = job::parse_id(&request.into_inner().job_id, "job_id").map_err(status)?;
        let manager = self.manager.clone();
        let kept = blocking(move || manager.checkpoints(id)).await?;
        Ok(Response::new(pb::ListCheckpointsResponse {
            checkpoints: kept.iter().map(convert::checkpoint).collect(),
        }))
    }

    type StreamMetricsStream = EventStream;

    async fn stream_metrics(
        &self,
        request: Request<pb::StreamMetricsRequest>,
    ) -> Result<Response<Self::StreamMetricsStream>, Status> {
        let r = request.into_inner();
        let id = job::parse_id(&r.job_id, "job_id").map_err(status)?;
        let events = self
            .manager
            .follow(id, r.from_episode, r.after_sequence)
            .map_err(status)?;
        let stream = ReceiverStream::new(events.into_inner())
            .map(|e| e.map(|e| convert::event(&e)).map_err(status));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn act(
        &self,
        request: Request<pb::ActRequest>,
    ) -> Result<Response<pb::ActResponse>, Status> {
        let r = request.into_inner();
        let id = job::parse_id(&r.job_id, "job_id").map_err(status)?;
        let which = convert::which(r.policy, "policy").map_err(status)?;
        let manager = self.manager.clone();
        let action =
            blocking(move || manager.act(id, which, &r.observation, r.stochastic, r.seed)).await?;
        Ok(Response::new(pb::ActResponse {
            action: action.values,
            policy_step: action.policy_step,
            index: action.index,
        }))
    }

    async fn export_policy(
        &self,
        request: Request<pb::ExportPolicyRequest>,
    ) -> Result<Response<pb::ExportPolicyResponse>, Status> {
        let r = request.into_inner();
        let id = job::parse_id(&r.job_id, "job_id").map_err(status)?;
        let which = convert::which(r.policy, "policy").map_err(status)?;
        let onnx = convert::onnx_format(r.format, "format").map_err(status)?;
        let manager = self.manager.clone();
        let (safetensors, description, step, onnx) = blocking(move || {
            let snapshot = manager.policy(id, which)?;
            let (weights, description) = snapshot.policy.export()?;
            Ok(if onnx {
                let model = snapshot.policy.to_onnx();
                (Vec::new(), description, snapshot.step, model)
            } else {
                (weights, description, snapshot.step, Vec::new())
            })
        })
        .await?;
        Ok(Response::new(pb::ExportPolicyResponse {
            safetensors,
            description_json: description.to_string(),
            policy_step: step,
            onnx,
        }))
    }

    async fn render_episode(
        &self,
        request: Request<pb::RenderEpisodeRequest>,
    ) -> Result<Response<pb::RenderEpisodeResponse>, Status> {
        let r = request.into_inner();
        let id = job::parse_id(&r.job_id, "job_id").map_err(status)?;
        let which = convert::which(r.policy, "policy").map_err(status)?;
        let gif = convert::render_gif(r.format, "format").map_err(status)?;
        if !gif && r.width != 0 {
            return Err(status(JobError::invalid(
                "width",
                "is for RENDER_FORMAT_GIF; frames are drawn by the client at any size",
            )));
        }
        if gif && r.width != 0 && !(render::MIN_SIDE..=render::MAX_SIDE).contains(&r.width) {
            return Err(status(JobError::invalid(
                "width",
                format!(
                    "{} is outside {} to {} pixels",
                    r.width,
                    render::MIN_SIDE,
                    render::MAX_SIDE
                ),
            )));
        }
        let actor = if r.random_policy {
            job::Actor::Random
        } else {
            job::Actor::Policy(which)
        };
        let manager = self.manager.clone();
        let slot = manager.render_slot().map_err(status)?;
        // Both the episode and the drawing run on the blocking pool, beside the runners.
        let response = blocking(move || {
            let _slot = slot;
            let episode = manager.render_episode(id, actor, r.seed, r.max_steps)?;
            let gif = if gif {
                let bytes = render::gif(&episode.frames, r.width).map_err(|e| match e {
                    render::RenderError::Size(render::SizeError { field, message }) => {
                        JobError::invalid(field, message)
                    }
                    e => JobError::Internal(e.to_string()),
                })?;
                Some(bytes)
            } else {
                None
            };
            Ok(convert::rendered(episode, gif))
        })
        .await?;
        Ok(Response::new(response))
    }

    async fn list_environments(
        &self,
        _request: Request<pb::ListEnvironmentsRequest>,
    ) -> Result<Response<pb::ListEnvironmentsResponse>, Status> {
        Ok(Response::new(pb::ListEnvironmentsResponse {
            environments: self.environments.clone(),
        }))
    }

    async fn list_algorithms(
        &self,
        _request: Request<pb::ListAlgorithmsRequest>,
    ) -> Result<Response<pb::ListAlgorithmsResponse>, Status> {
        Ok(Response::new(pb::ListAlgorithmsResponse {
            algorithms: self.algorithms.clone(),
        }))
    }
}
