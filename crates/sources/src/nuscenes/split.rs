//! The PON train / val split of the nuScenes scenes (Roddick & Cipolla, CVPR 2020), which
//! the paper and its reference code use (docs/protocol.md §4.8). The lists are data files beside
//! this one (`pon_train.txt`, `pon_val.txt`: one scene name per line, `#` comments), compiled in.

use std::collections::HashSet;
use std::sync::OnceLock;

use dataset::Split;

const TRAIN: &str = include_str!("pon_train.txt");
const VAL: &str = include_str!("pon_val.txt");

fn names(text: &'static str) -> impl Iterator<Item = &'static str> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
}

struct Lists {
    train: HashSet<&'static str>,
    val: HashSet<&'static str>,
}

fn lists() -> &'static Lists {
    static LISTS: OnceLock<Lists> = OnceLock::new();
    LISTS.get_or_init(|| Lists {
        train: names(TRAIN).collect(),
        val: names(VAL).collect(),
    })
}

/// The split of a scene by its name (`scene-0061`): `train`, `val`, or `unassigned` for
/// a scene in neither list (the test scenes, and any scene of another release).
pub fn pon_split(scene_name: &str) -> Split {
    let l = lists();
    if l.train.contains(scene_name) {
        Split::Train
    } else if l.val.contains(scene_name) {
        Split::Val
    } else {
        Split::Unassigned
    }
}

/// The number of scenes in the train and val lists.
#[cfg(test)]
pub(crate) fn pon_sizes() -> (usize, usize) {
    let l = lists();
    (l.train.len(), l.val.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lists_have_the_published_sizes_and_do_not_overlap() {
        assert_eq!(pon_sizes(), (698, 148));
        assert_eq!(names(TRAIN).count(), 698, "no duplicates in train");
        assert_eq!(names(VAL).count(), 148, "no duplicates in val");
        assert!(lists().train.is_disjoint(&lists().val));
    }

    #[test]
    fn known_scenes() {
        // scene-0061 (the nuscenes-frame test data, v1.0-mini) is a PON training scene;
        // scene-0001 opens the val list.
        assert_eq!(pon_split("scene-0061"), Split::Train);
        assert_eq!(pon_split("scene-0001"), Split::Val);
        assert_eq!(pon_split("scene-9999"), Split::Unassigned);
    }
}
