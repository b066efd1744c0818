//! Opening the pose service: its config, its errors, and the node with both ports' factories.

use std::path::{Path, PathBuf};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event as event_factory;
use iceoryx2::service::port_factory::publish_subscribe as pubsub_factory;

use super::wire::{DEFAULT_SERVICE, ServiceSettings, WirePose};

/// Where to find the pose service.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseServiceConfig {
    /// Service name (publish-subscribe and event share it).
    pub service: String,
    /// iceoryx2 config file. `None` uses iceoryx2's built-in defaults (no lookup of config files,
    /// which would depend on the current directory), as the camera's side does: to use a file,
    /// name it on both sides.
    pub iceoryx2_config: Option<PathBuf>,
    /// The node's name, shown by `iox2 node list`.
    pub node_name: String,
}

impl Default for PoseServiceConfig {
    fn default() -> Self {
        Self {
            service: DEFAULT_SERVICE.to_string(),
            iceoryx2_config: None,
            node_name: "softgaitd".to_string(),
        }
    }
}

/// Setting up or using the pose service failed.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// The service name is not a valid iceoryx2 service name.
    #[error("invalid pose service name {name:?}: {detail}")]
    ServiceName {
        /// The name given.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid iceoryx2 node name {name:?}: {detail}")]
    NodeName {
        /// The name given.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The iceoryx2 config file cannot be used.
    #[error("cannot load iceoryx2 config {path}: {detail}")]
    Config {
        /// The file.
        path: PathBuf,
        /// iceoryx2's reason.
        detail: String,
    },
    /// An iceoryx2 call failed; `what` names the step.
    #[error("iceoryx2: cannot {what} on service {service:?}: {detail}")]
    Iceoryx {
        /// The step that failed.
        what: &'static str,
        /// The service.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
}

pub(super) fn iox_error(what: &'static str, service: &str, e: impl core::fmt::Debug) -> PoseError {
    PoseError::Iceoryx {
        what,
        service: service.to_string(),
        detail: format!("{e:?}"),
    }
}

/// The node and the two services, opened (or created) with [`ServiceSettings::DEFAULT`].
pub(super) struct PoseService {
    pub(super) node: Node<ipc::Service>,
    pub(super) pubsub: pubsub_factory::PortFactory<ipc::Service, WirePose, ()>,
    pub(super) event: event_factory::PortFactory<ipc::Service>,
    pub(super) service: String,
}

fn load_iceoryx2_config(path: &Path) -> Result<Config, PoseError> {
    let config_error = |detail: String| PoseError::Config {
        path: path.to_path_buf(),
        detail,
    };
    if !path.is_file() {
        return Err(config_error("no such file".to_string()));
    }
    let text = path
        .to_str()
        .ok_or_else(|| config_error("the path is not UTF-8".to_string()))?;
    let file_path = FilePath::new(text.as_bytes()).map_err(|e| config_error(format!("{e:?}")))?;
    Config::from_file(&file_path).map_err(|e| config_error(format!("{e:?}")))
}

impl PoseService {
    pub(super) fn check_publishers(&self) -> Result<PublisherHealth, PoseError> {
        self.check_publisher_nodes(|_| {})
    }

    /// [`PoseService::check_publishers`], handing each node with publishers to `each` first.
    pub(super) fn check_publisher_nodes(
        &self,
        mut each: impl FnMut(PublisherNode),
    ) -> Result<PublisherHealth, PoseError> {
        let mut health = PublisherHealth::default();
        let dynamic = self.pubsub.dynamic_config();
        let publishers_of = |node_id: &UniqueNodeId| {
            let mut count = 0;
            dynamic.list_publishers(|details| {
                if details.node_id == *node_id {
                    count += 1;
                }
                CallbackProgression::Continue
            });
            count
        };
        let mut dead_nodes = 0;
        self.pubsub
            .nodes(|state| {
                match state {
                    NodeState::Alive(view) => {
                        let n = publishers_of(view.id());
                        health.alive_publishers += n;
                        if n > 0 {
                            each(PublisherNode::of(&view, n, true));
                        }
                    }
                    NodeState::Dead(view) => {
                        dead_nodes += 1;
                        let n = publishers_of(view.id());
                        health.dead_publishers += n;
                        if n > 0 {
                            each(PublisherNode::of(&view, n, false));
                        }
                    }
                    NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
                }
                CallbackProgression::Continue
            })
            .map_err(|e| iox_error("list the nodes", &self.service, e))?;
        if dead_nodes > 0 {
            let cleanup = self.pubsub.try_cleanup_dead_nodes();
            let event_cleanup = self.event.try_cleanup_dead_nodes();
            health.dead_nodes_removed = cleanup.cleanups + event_cleanup.cleanups;
            health.failed_cleanups = cleanup.failed_cleanups + event_cleanup.failed_cleanups;
        }
        Ok(health)
    }

    pub(super) fn open(config: &PoseServiceConfig) -> Result<Self, PoseError> {
        let settings = ServiceSettings::DEFAULT;
        let service = config.service.as_str();
        let service_name = ServiceName::new(service).map_err(|e| PoseError::ServiceName {
            name: service.to_string(),
            detail: format!("{e:?}"),
        })?;
        let node_name = NodeName::new(&config.node_name).map_err(|e| PoseError::NodeName {
            name: config.node_name.clone(),
            detail: format!("{e:?}"),
        })?;
        // Disabled: iceoryx2's own SIGTERM/SIGINT handler would replace the daemon's and
        // swallow SIGTERM (see shared/notes/iceoryx2.md).
        // Without a file, iceoryx2's defaults given explicitly: left to itself it looks up
        // config files (relative to the current directory too) and warns "No config file was
        // loaded" on every start. The camera's side does the same (transport.py).
        let iox_config = match &config.iceoryx2_config {
            Some(path) => load_iceoryx2_config(path)?,
            None => Config::default(),
        };
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&iox_config)
            .create::<ipc::Service>()
            .map_err(|e| iox_error("create a node", service, e))?;
        let pubsub = node
            .service_builder(&service_name)
            .publish_subscribe::<WirePose>()
            .subscriber_max_buffer_size(settings.subscriber_max_buffer_size)
            .history_size(settings.history_size)
            .max_publishers(settings.max_publishers)
            .max_subscribers(settings.max_subscribers)
            .max_nodes(settings.max_nodes)
            .open_or_create()
            .map_err(|e| iox_error("open the publish-subscribe service", service, e))?;
        let event = node
            .service_builder(&service_name)
            .event()
            .max_notifiers(settings.max_notifiers)
            .max_listeners(settings.max_listeners)
            .max_nodes(settings.max_nodes)
            .open_or_create()
            .map_err(|e| iox_error("open the event service", service, e))?;
        Ok(Self {
            node,
            pubsub,
            event,
            service: service.to_string(),
        })
    }
}

/// The publishers on the service, as found by
/// [`PoseSubscriber::check_publishers`](super::PoseSubscriber::check_publishers).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublisherHealth {
    /// Publishers whose node is alive.
    pub alive_publishers: usize,
    /// Publishers whose process died (before cleanup).
    pub dead_publishers: usize,
    /// Dead nodes (publishers or subscribers) removed from the service now.
    pub dead_nodes_removed: u64,
    /// Dead nodes that could not be removed (another user's, or being cleaned elsewhere).
    pub failed_cleanups: u64,
}

/// One node with publishers on the pose service (a camera process), as
/// [`PoseMonitor::check_publisher_nodes`](super::PoseMonitor::check_publisher_nodes) found it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublisherNode {
    /// iceoryx2's unique node id: a restarted camera is a new node.
    pub id: u128,
    /// The node's name ("" when its details could not be read).
    pub name: String,
    pub publishers: usize,
    /// false: its process died (the node's resources are removed by this check).
    pub alive: bool,
}

impl PublisherNode {
    pub(super) fn of(view: &impl NodeView, publishers: usize, alive: bool) -> PublisherNode {
        PublisherNode {
            id: view.id().value(),
            name: view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default(),
            publishers,
            alive,
        }
    }
}
