//! Approximate-time pairing of colour and depth images, with a latest-only policy: the node
//! holds at most one colour image and a few depth images, so a node slower than its camera
//! drops frames instead of queueing them.

use std::collections::VecDeque;

use crate::msg::Image;

/// Depth images kept to pair with a later colour image.
const DEPTH_KEPT: usize = 8;

#[derive(Default)]
pub struct Pairing {
    colour: Option<Image>,
    depth: VecDeque<Image>,
    /// Colour images replaced before they were paired and planned on.
    pub dropped: u64,
}

impl Pairing {
    pub fn push_colour(&mut self, image: Image) {
        if self.colour.replace(image).is_some() {
            self.dropped += 1;
        }
    }

    pub fn push_depth(&mut self, image: Image) {
        if self.depth.len() == DEPTH_KEPT {
            self.depth.pop_front();
        }
        self.depth.push_back(image);
    }

    /// The latest colour image and the depth image nearest to it in time, when their stamps
    /// differ by at most `max_skew_ns`. Both are taken; older depth images are dropped.
    pub fn take_pair(&mut self, max_skew_ns: i64) -> Option<(Image, Image)> {
        let stamp = self.colour.as_ref()?.header.stamp.nanos();
        let (i, skew) = self
            .depth
            .iter()
            .enumerate()
            .map(|(i, d)| (i, (d.header.stamp.nanos() - stamp).abs()))
            .min_by_key(|&(_, skew)| skew)?;
        if skew > max_skew_ns {
            return None;
        }
        let depth = self.depth.remove(i)?;
        self.depth.drain(..i);
        Some((self.colour.take()?, depth))
    }

    /// How many images the node holds (bounded: one colour image, `DEPTH_KEPT` depth).
    pub fn held(&self) -> usize {
        self.colour.is_some() as usize + self.depth.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Time};

    fn at(ms: i64) -> Image {
        Image {
            header: Header {
                stamp: Time {
                    sec: (ms / 1000) as i32,
                    nanosec: (ms % 1000 * 1_000_000) as u32,
                },
                frame_id: String::new(),
            },
            ..Default::default()
        }
    }

    #[test]
    fn pairs_the_latest_colour_with_the_nearest_depth_within_the_skew() {
        let mut p = Pairing::default();
        for ms in [0, 33, 66, 100] {
            p.push_depth(at(ms));
        }
        p.push_colour(at(10));
        p.push_colour(at(70)); // replaces the unplanned 10 ms image
        assert_eq!(p.dropped, 1);
        let (c, d) = p.take_pair(20_000_000).unwrap();
        assert_eq!(
            (c.header.stamp.nanos(), d.header.stamp.nanos()),
            (70_000_000, 66_000_000)
        );
        assert_eq!(p.held(), 1, "older depth images go, the 100 ms one stays");
        p.push_colour(at(300));
        assert!(p.take_pair(20_000_000).is_none(), "no depth within 20 ms");
        for ms in 0..100 {
            p.push_depth(at(ms));
        }
        assert!(p.held() <= 1 + DEPTH_KEPT);
    }
}
