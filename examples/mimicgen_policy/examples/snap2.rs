use mimicgen_policy::dataset::generate::expert_success_rate;
use mimicgen_policy::sim::*;
fn main() {
    for kind in [TaskKind::Lift, TaskKind::Stack, TaskKind::StackThree] {
        for level in [Level::D0, Level::D1] {
            let cfg = EnvConfig::new(Task { kind, level }, 84);
            let (ok, n) = expert_success_rate(cfg, 0..200);
            println!("{kind} {level}: {ok}/{n}");
        }
    }
}
