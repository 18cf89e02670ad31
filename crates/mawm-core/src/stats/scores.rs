//! Reference scores: the 26 Atari 100k games with the random and human scores of the paper's
//! Table 1, and the human-normalised score (spec §2.2).

/// (game, random score, human score), as in \[P\] Table 1.
pub const ATARI_100K: [(&str, f64, f64); 26] = [
    ("Alien", 227.8, 7127.7),
    ("Amidar", 5.8, 1719.5),
    ("Assault", 222.4, 742.0),
    ("Asterix", 210.0, 8503.3),
    ("BankHeist", 14.2, 753.1),
    ("BattleZone", 2360.0, 37187.5),
    ("Boxing", 0.1, 12.1),
    ("Breakout", 1.7, 30.5),
    ("ChopperCommand", 811.0, 7387.8),
    ("CrazyClimber", 10780.5, 35829.4),
    ("DemonAttack", 152.1, 1971.0),
    ("Freeway", 0.0, 29.6),
    ("Frostbite", 65.2, 4334.7),
    ("Gopher", 257.6, 2412.5),
    ("Hero", 1027.0, 30826.4),
    ("Jamesbond", 29.0, 302.8),
    ("Kangaroo", 52.0, 3035.0),
    ("Krull", 1598.0, 2665.5),
    ("KungFuMaster", 258.5, 22736.3),
    ("MsPacman", 307.3, 6951.6),
    ("Pong", -20.7, 14.6),
    ("PrivateEye", 24.9, 69571.3),
    ("Qbert", 163.9, 13455.0),
    ("RoadRunner", 11.5, 7845.0),
    ("Seaquest", 68.4, 42054.7),
    ("UpNDown", 533.4, 11693.2),
];

/// Finds a game by name, ignoring case, `_` and `-` (`pong`, `ms_pacman`, `MsPacman`).
pub fn atari_game(name: &str) -> Option<(&'static str, f64, f64)> {
    let norm = |s: &str| {
        s.chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .collect::<String>()
            .to_ascii_lowercase()
    };
    let n = norm(name);
    ATARI_100K.iter().copied().find(|(g, _, _)| norm(g) == n)
}

/// HNS = (score − random)/(human − random).
pub fn human_normalized(game: &str, score: f64) -> Option<f64> {
    atari_game(game).map(|(_, r, h)| (score - r) / (h - r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pong_hns_matches_the_paper() {
        // Spec §2.2: Pong 20.1 → 1.156.
        assert!((human_normalized("pong", 20.1).unwrap() - 1.156).abs() < 1e-3);
        assert_eq!(atari_game("ms_pacman").unwrap().0, "MsPacman");
        assert!(atari_game("tetris").is_none());
    }
}
