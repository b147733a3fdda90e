//! A ROS 2 navigation node around the engine (`embodied-diffusion-ros2`), speaking DDS
//! through `ros2-client` (RustDDS): no ROS installation needed, and any ROS 2 peer on a
//! DDS RMW (Fast DDS, Cyclone DDS, Connext) talks to it.

pub mod bag;
pub mod convert;
#[cfg(feature = "node")]
pub mod dds;
pub mod msg;
#[cfg(feature = "node")]
pub mod node;
pub mod odometry;
pub mod pairing;
pub mod params;
pub mod tf;
