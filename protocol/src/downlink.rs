//! What the learner sends every reader of its run, as a reader holds it: the weights and
//! control subscribers, the listener of the learner's wake-ups, and the rules for what a
//! receive hands on (the newest valid snapshot newer than the last one handed on; the newest
//! valid control state with a `seq` not seen before). The actor
//! (`actor::ActorEndpoint`) and the observer (`observer::RunObserver`) both
//! read through one [`Downlink`].
//!
//! Also [`open_with_retry`], the one place that waits for a service the learner has not created
//! yet.

use std::time::Duration;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe};

use crate::error::ProtocolError;
use crate::ids::{RunId, WeightsVersion};
use crate::messages::{Control, ControlMessage};
use crate::names::{self, ServiceNames};
use crate::validate::{MessageKind, RejectionCounts};
use crate::wake::{self, Svc};
use crate::weights::{WeightsHeader, WeightsSpec, validate_weights};

/// Retries `open` every 20 ms while it fails because the service does not exist yet
/// (`does_not_exist`), for at most `timeout` (a zero timeout tries once), saying every few
/// seconds that it waits ([`wake::LearnerWait`]); any other failure is returned at once.
pub(crate) fn open_with_retry<T, E: core::fmt::Debug>(
    service: &str,
    run_id: &RunId,
    timeout: Duration,
    mut open: impl FnMut() -> Result<T, E>,
    does_not_exist: impl Fn(&E) -> bool,
) -> Result<T, ProtocolError> {
    let mut wait = wake::LearnerWait::new(run_id, timeout);
    loop {
        match open() {
            Ok(port_factory) => return Ok(port_factory),
            Err(e) if does_not_exist(&e) => {
                if wait.over() {
                    return Err(ProtocolError::ServiceMissing {
                        service: service.to_string(),
                        run_id: run_id.to_string(),
                        waited: wait.waited(),
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(ProtocolError::ipc(service, "service open", e)),
        }
    }
}

/// "Does not exist yet" for [`open_with_retry`].
pub(crate) fn pubsub_missing(e: &PublishSubscribeOpenError) -> bool {
    matches!(e, PublishSubscribeOpenError::DoesNotExist)
}

/// "Does not exist yet" for [`open_with_retry`].
pub(crate) fn event_missing(e: &EventOpenError) -> bool {
    matches!(e, EventOpenError::DoesNotExist)
}

/// A reader's side of the learner's weights, control and `to_actors` services.
pub(crate) struct Downlink {
    // Ports before services (fields drop in order).
    weights_sub: Subscriber<Svc, [f32], WeightsHeader>,
    control_sub: Subscriber<Svc, ControlMessage, ()>,
    waiter: wake::Waiter,
    _weights: publish_subscribe::PortFactory<Svc, [f32], WeightsHeader>,
    _control: publish_subscribe::PortFactory<Svc, ControlMessage, ()>,
    _to_actors: event_factory::PortFactory<Svc>,
    names: ServiceNames,
    run_tag: u64,
    spec: WeightsSpec,
    latent_dim: u32,
    held_weights: Option<WeightsVersion>,
    last_control_seq: Option<u64>,
}

impl Downlink {
    /// Opens the three services on `node`, waiting up to `timeout` for each to exist, and their
    /// ports. Snapshots are checked against `spec` and `latent_dim`.
    pub(crate) fn open(
        node: &Node<Svc>,
        run_id: &RunId,
        timeout: Duration,
        spec: WeightsSpec,
        latent_dim: u32,
    ) -> Result<Self, ProtocolError> {
        let names = ServiceNames::new(run_id);
        let to_actors_name = names::service_name(&names.to_actors)?;
        let to_actors = open_with_retry(
            &names.to_actors,
            run_id,
            timeout,
            || node.service_builder(&to_actors_name).event().open(),
            event_missing,
        )?;
        let weights_name = names::service_name(&names.weights)?;
        let weights = open_with_retry(
            &names.weights,
            run_id,
            timeout,
            || {
                node.service_builder(&weights_name)
                    .publish_subscribe::<[f32]>()
                    .user_header::<WeightsHeader>()
                    .open()
            },
            pubsub_missing,
        )?;
        let control_name = names::service_name(&names.control)?;
        let control = open_with_retry(
            &names.control,
            run_id,
            timeout,
            || node.service_builder(&control_name).publish_subscribe::<ControlMessage>().open(),
            pubsub_missing,
        )?;
        let weights_sub = weights
            .subscriber_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.weights, "subscriber create", e))?;
        let control_sub = control
            .subscriber_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.control, "subscriber create", e))?;
        let listener = to_actors
            .listener_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_actors, "listener create", e))?;
        let waiter = wake::Waiter::new(listener, &names.to_actors)?;
        Ok(Self {
            weights_sub,
            control_sub,
            waiter,
            _weights: weights,
            _control: control,
            _to_actors: to_actors,
            names,
            run_tag: run_id.tag(),
            spec,
            latent_dim,
            held_weights: None,
            last_control_seq: None,
        })
    }

    /// The listener of the learner's wake-ups.
    pub(crate) fn waiter(&self) -> &wake::Waiter {
        &self.waiter
    }

    /// Whether a snapshot or a control message is waiting.
    pub(crate) fn pending(&self) -> Result<bool, ProtocolError> {
        Ok(self
            .weights_sub
            .has_samples()
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "has samples", e))?
            || self
                .control_sub
                .has_samples()
                .map_err(|e| ProtocolError::ipc(&self.names.control, "has samples", e))?)
    }

    /// The newest valid control state whose `seq` is newer than every one handed on before
    /// (as sent, and parsed), or `None`. Invalid ones are counted in `rejections`.
    pub(crate) fn try_recv_control(
        &mut self,
        rejections: &mut RejectionCounts,
    ) -> Result<Option<(ControlMessage, Control)>, ProtocolError> {
        let mut newest = None;
        while let Some(sample) = self
            .control_sub
            .receive()
            .map_err(|e| ProtocolError::ipc(&self.names.control, "receive", e))?
        {
            let message = *sample.payload();
            drop(sample);
            match message.to_control(self.run_tag) {
                Ok(control) if self.last_control_seq.is_none_or(|s| control.seq > s) => {
                    self.last_control_seq = Some(control.seq);
                    newest = Some((message, control));
                }
                // The same state handed over again (history to a reconnecting port): not news.
                Ok(_) => {}
                Err(rejection) => rejections.record(MessageKind::Control, &rejection, &self.names.control),
            }
        }
        Ok(newest)
    }

    /// The newest valid snapshot newer than the last one handed on, still in shared memory, or
    /// `None`. Invalid ones are counted in `rejections`.
    ///
    /// If a newer but invalid snapshot arrives after a valid one in the same call, the valid
    /// one is already released (two borrows at most: the one the caller holds and the one
    /// being received), and this returns `None`: the reader keeps what it has.
    pub(crate) fn try_recv_weights(
        &mut self,
        rejections: &mut RejectionCounts,
    ) -> Result<Option<Sample<Svc, [f32], WeightsHeader>>, ProtocolError> {
        let mut newest = None;
        loop {
            let pending = self
                .weights_sub
                .has_samples()
                .map_err(|e| ProtocolError::ipc(&self.names.weights, "has samples", e))?;
            if !pending {
                break;
            }
            // Whatever is pending was published after `newest`.
            newest = None;
            let Some(sample) = self
                .weights_sub
                .receive()
                .map_err(|e| ProtocolError::ipc(&self.names.weights, "receive", e))?
            else {
                break;
            };
            match validate_weights(
                sample.user_header(),
                sample.payload(),
                &self.spec,
                self.latent_dim,
                self.run_tag,
                self.held_weights,
            ) {
                Ok(()) => newest = Some(sample),
                Err(rejection) => rejections.record(MessageKind::Weights, &rejection, &self.names.weights),
            }
        }
        if let Some(sample) = &newest {
            self.held_weights = Some(WeightsVersion(sample.user_header().weights_version));
        }
        Ok(newest)
    }
}
