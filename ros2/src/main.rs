//! `embodied-diffusion-ros2 [--ros-args -p name:=value ...]`: see docs/ros2.md.
//! Runs until it is stopped (Ctrl-C, SIGTERM).

use embodied_diffusion_ros2::dds::Discovery;
use embodied_diffusion_ros2::node::run;
use embodied_diffusion_ros2::params::Params;

fn main() {
    let result = Params::from_args(std::env::args())
        .and_then(|p| Discovery::from_env().map(|d| (p, d)))
        .and_then(|(p, d)| {
            eprintln!(
                "[embodied_diffusion] domain {}{}; {} -> {}",
                d.domain_id,
                if d.localhost_only {
                    ", localhost only"
                } else {
                    ""
                },
                p.image_topic,
                p.path_topic
            );
            run(&p, d, || false)
        });
    if let Err(e) = result {
        eprintln!("embodied-diffusion-ros2: {e}");
        std::process::exit(1);
    }
}
