//! The fault injector's tests: fault specs parsed and round-tripped, and a seeded injector.

use super::*;

#[test]
fn parses_every_kind_and_round_trips() {
    let s = "corrupt=0.001,drop=0.002,outage=300@4,disconnect@13.5,freeze=500@6,\
             sensor-dropout=1000@7,estop@11,nan@9,freeze-fresh=400@2,tx-loss=300@3,\
             rx-loss=250@3.5,uncommanded=800@5,console-loss=3000@6,clock-back=200@7,\
             robot-fault=drive@8,robot-estop@8.5,jump@10";
    let f: FaultSpec = s.parse().unwrap();
    assert_eq!(f.corrupt, 0.001);
    assert_eq!(f.drop, 0.002);
    assert_eq!(
        f.outages,
        vec![Window {
            start_us: 4_000_000,
            duration_us: 300_000
        }]
    );
    assert_eq!(f.disconnect_us, Some(13_500_000));
    assert_eq!(f.freezes[0].duration_us, 500_000);
    assert_eq!(f.sensor_dropouts[0].start_us, 7_000_000);
    assert_eq!(f.estops_us, vec![11_000_000]);
    assert_eq!(f.nans_us, vec![9_000_000]);
    let again: FaultSpec = f.to_string().parse().unwrap();
    assert_eq!(again, f);
    assert_eq!("".parse::<FaultSpec>().unwrap(), FaultSpec::default());
    assert!(f.robot_link_down(4_100_000) && !f.robot_link_down(4_300_000));
    assert!(f.robot_link_down(20_000_000));
    assert!(f.sensor_garbage(9_500_000) && !f.sensor_garbage(10_000_000));
    assert!(f.frozen_fresh(2_100_000) && !f.frozen_fresh(2_500_000));
    assert!(f.robot_tx_lost(3_100_000) && !f.robot_rx_lost(3_100_000));
    assert!(f.robot_rx_lost(3_600_000) && !f.robot_tx_lost(3_600_000));
    assert_eq!(f.clock_back_us(6_000_000), 0);
    assert_eq!(f.clock_back_us(7_000_000), 200_000);
    assert_eq!(
        f.robot_faults_at(8_600_000).collect::<Vec<_>>(),
        vec![RobotFaultKind::Drive, RobotFaultKind::Estop]
    );
    assert_eq!(f.robot_faults_at(9_600_000).count(), 0);
    assert!(f.console_silent(8_000_000) && !f.console_silent(9_100_000));
    assert_eq!(f.jumps_by(9_000_000), 0);
    assert_eq!(f.jumps_by(10_000_000), 1);
    assert!(f.uncommanded_at(5_500_000).is_some());
}

#[test]
fn malformed_specs_name_the_bad_item() {
    for (spec, needle) in [
        ("corrupt=2", "corrupt=2"),
        ("drop=x", "drop=x"),
        ("outage=300", "outage=300"),
        ("outage=-1@2", "outage=-1@2"),
        ("freeze=10@-3", "freeze=10@-3"),
        ("disconnect", "disconnect@S"),
        ("estop=1", "estop@S"),
        ("bogus@3", "bogus@3"),
        ("robot-fault=gear@3", "drive|joint|link|watchdog"),
        ("robot-fault@3", "robot-fault=drive"),
        ("jump=3", "jump@S"),
        ("tx-loss@3", "tx-loss=MS@S"),
        ("clock-back=0@3", "clock-back=0@3"),
        ("corrupt=0.1,corrupt=0.2", "corrupt=0.2"),
        ("nan@1,,estop@2", "empty"),
    ] {
        let e = spec.parse::<FaultSpec>().unwrap_err().to_string();
        assert!(e.contains(needle), "{spec}: {e}");
    }
}

#[test]
fn injector_is_seeded_and_counts() {
    let data: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
    let run = |seed| {
        let mut inj = ByteInjector::new(0.01, 0.02, SplitMix64::new(seed));
        let mut out = Vec::new();
        inj.apply(&data, &mut out);
        (out, inj.stats)
    };
    let (a, sa) = run(1);
    let (b, sb) = run(1);
    let (c, _) = run(2);
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    assert_ne!(a, c);
    assert_eq!(a.len() as u64, 10_000 - sa.dropped);
    assert!((100..300).contains(&sa.dropped), "{sa:?}");
    assert!((40..170).contains(&sa.corrupted), "{sa:?}");
    assert!(ByteInjector::clean().stats.bytes == 0);
}
