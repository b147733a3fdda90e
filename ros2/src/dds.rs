//! DDS plumbing shared by the node and the simulator: discovery from ROS 2's environment
//! switches, the QoS profiles, and typed topics by their ROS names.

use std::net::Ipv4Addr;

use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{Context, MessageTypeName, Name, Node, Publisher, QosProfile, Subscription};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// Where DDS may talk, from ROS 2's own switches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Discovery {
    pub domain_id: u16,
    /// `ROS_LOCALHOST_ONLY=1` or `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`: 127.0.0.1 only.
    pub localhost_only: bool,
}

impl Discovery {
    pub fn from_env() -> Result<Self, String> {
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
        let domain_id = match var("ROS_DOMAIN_ID") {
            None => 0,
            Some(v) => v
                .parse::<u16>()
                .ok()
                .filter(|&d| d <= 232)
                .ok_or_else(|| format!("ROS_DOMAIN_ID `{v}`: need 0 to 232"))?,
        };
        let localhost_only = var("ROS_LOCALHOST_ONLY").as_deref() == Some("1")
            || var("ROS_AUTOMATIC_DISCOVERY_RANGE")
                .is_some_and(|v| v.eq_ignore_ascii_case("localhost"));
        Ok(Discovery {
            domain_id,
            localhost_only,
        })
    }

    pub fn context(&self) -> Result<Context, String> {
        let mut builder = DomainParticipantBuilder::new(self.domain_id);
        if self.localhost_only {
            builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
        }
        let participant = builder
            .build()
            .map_err(|e| format!("DDS participant on domain {}: {e:?}", self.domain_id))?;
        Context::from_domain_participant(participant).map_err(|e| format!("ROS 2 context: {e:?}"))
    }
}

/// Sensor streams: best effort, the latest few samples.
pub const SENSOR_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_best_effort()
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 2 });

/// Outputs: reliable, as navigation stacks subscribe to paths.
pub const OUTPUT_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 5 });

/// A topic of `package/kind` messages by its ROS name (`/a/b/c`: namespace `/a/b`, base `c`).
pub fn ros_topic(
    node: &Node,
    topic: &str,
    package: &str,
    kind: &str,
    qos: &QosProfile,
) -> Result<Topic, String> {
    let t = topic.trim_start_matches('/');
    let (ns, base) = match t.rsplit_once('/') {
        Some((ns, base)) => (format!("/{ns}"), base),
        None => ("/".to_string(), t),
    };
    let name = Name::new(&ns, base).map_err(|e| format!("topic `{topic}`: {e:?}"))?;
    node.create_topic(&name, MessageTypeName::new(package, kind), qos)
        .map_err(|e| format!("topic {topic}: {e:?}"))
}

/// A best-effort subscription ([`SENSOR_QOS`]) to `topic` of type `package/kind`.
pub fn subscribe<M: DeserializeOwned + 'static>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
) -> Result<Subscription<M>, String> {
    subscribe_with(node, topic, package, kind, SENSOR_QOS)
}

/// A reliable publisher ([`OUTPUT_QOS`]) on `topic` of type `package/kind`.
pub fn advertise<M: Serialize>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
) -> Result<Publisher<M>, String> {
    advertise_with(node, topic, package, kind, OUTPUT_QOS)
}

/// Latched topics (`/tf_static`, a goal): reliable and transient-local, so that a
/// subscriber that joins later still gets the last sample, as ROS 2's `/tf_static` does.
pub const LATCHED_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::TransientLocal)
    .history(History::KeepLast { depth: 1 });

/// Velocity commands: reliable, the latest only.
pub const COMMAND_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 1 });

/// [`subscribe`] with a QoS of the caller's.
pub fn subscribe_with<M: DeserializeOwned + 'static>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
    qos: QosProfile,
) -> Result<Subscription<M>, String> {
    let t = ros_topic(node, topic, package, kind, &qos)?;
    node.create_subscription::<M>(&t, Some(qos))
        .map_err(|e| format!("subscribing to {topic}: {e:?}"))
}

/// [`advertise`] with a QoS of the caller's.
pub fn advertise_with<M: Serialize>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
    qos: QosProfile,
) -> Result<Publisher<M>, String> {
    let t = ros_topic(node, topic, package, kind, &qos)?;
    node.create_publisher::<M>(&t, Some(qos))
        .map_err(|e| format!("publishing {topic}: {e:?}"))
}
