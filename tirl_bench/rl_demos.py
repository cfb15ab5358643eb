"""Expert demos in SAC (ours): replayed into the replay buffer, cloned into the actor before SAC, and kept as a
Q-filtered behaviour-cloning term in the actor's loss during SAC, or mixed into every batch with an RLPD critic.
Used by ``tirl_bench.rl``'s ``+bc``, ``+bcq`` and ``+rlpd`` agents."""

from __future__ import annotations

import numpy as np


def demo_batch(model, n_transitions: int):
    """The first ``n_transitions`` of SAC's replay buffer (the replayed demos) as tensors: (obs dict, actions in
    SB3's scaled action space)."""
    import torch

    buf = model.replay_buffer
    obs = {k: torch.as_tensor(v[:n_transitions, 0]) for k, v in buf.observations.items()}
    return obs, torch.as_tensor(buf.actions[:n_transitions, 0])


def clone_demos(model, n_transitions: int, *, steps: int, seed: int, batch: int = 256, lr: float = 1e-3) -> float:
    """Behaviour cloning before SAC (ours, as in SAC-from-demonstrations setups): fit the actor's deterministic
    action to the first ``n_transitions`` of the replay buffer (the replayed demos) by mean squared error in
    SB3's scaled action space, ``steps`` Adam steps. Returns the last batch's loss."""
    import torch

    obs, actions = demo_batch(model, n_transitions)
    opt = torch.optim.Adam(model.actor.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    loss = torch.zeros(())
    for _ in range(steps):
        idx = torch.randint(0, n_transitions, (min(batch, n_transitions),), generator=gen)
        loss = ((model.actor({k: v[idx] for k, v in obs.items()}, deterministic=True) - actions[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def add_demos_to_replay(model, env, train_demos, copies: int) -> int:
    """Replay each demo's actions in the training env (its duration and goal; the physics is deterministic, so
    these are the demo's own transitions, rewarded as the agent is) and store them ``copies`` times in SAC's
    replay buffer. Returns the number of transitions added. Leaves the env to be reset by ``learn``."""
    added = 0
    for d in train_demos:
        obs, _ = env.reset(options={"duration": d.duration, "goal_offset": d.env_kwargs["goal_offset"]})
        for a in d.actions:
            next_obs, r, term, trunc, info = env.step(a)
            info = {**info, "TimeLimit.truncated": trunc and not term}
            batched = [{k: v[None] for k, v in o.items()} for o in (obs, next_obs)]
            for _ in range(copies):
                model.replay_buffer.add(
                    *batched,
                    model.policy.scale_action(np.asarray(a)[None]),
                    np.array([r]),
                    np.array([term or trunc]),
                    [info],
                )
            added += copies
            obs = next_obs
    return added


def filtered_bc_loss(policy_actions, demo_actions, q_demo, q_policy, alpha: float):
    """The actor-loss term that keeps SAC near the demos: the squared error to the demo action (mean over the
    batch and action dims, as TD3+BC) on the states where the critic rates the demo action above the actor's
    own (Nair et al. 2018's Q-filter), weighted by mean |Q(s, pi(s))| / ``alpha`` (TD3+BC's normalisation,
    written for a loss in which -Q has weight 1; Fujimoto and Gu 2021 use alpha = 2.5). Shapes: actions (B, A),
    Q values (B,)."""
    keep = (q_demo > q_policy).to(policy_actions.dtype)
    weight = q_policy.abs().mean() / alpha
    return weight.detach() * (keep[:, None] * (policy_actions - demo_actions) ** 2).mean()


def keep_demo_bc(model, n_transitions: int, *, alpha: float, seed: int, batch: int = 256):
    """Adds ``filtered_bc_loss`` on a batch of the replayed demos to every actor update of SB3's SAC: a step
    pre-hook on the actor's optimizer adds its gradient to the SAC loss's before Adam steps. Returns the hook's
    handle (``.remove()`` stops it)."""
    import torch

    obs, actions = demo_batch(model, n_transitions)
    gen = torch.Generator().manual_seed(seed)

    def q_min(o, a):
        return torch.cat(model.critic(o, a), dim=1).min(dim=1).values

    def add_bc_gradient(optimizer, args, kwargs) -> None:
        idx = torch.randint(0, n_transitions, (min(batch, n_transitions),), generator=gen)
        o, a = {k: v[idx] for k, v in obs.items()}, actions[idx]
        pi = model.actor(o, deterministic=True)
        with torch.no_grad():
            q_demo, q_pi = q_min(o, a), q_min(o, pi)
        filtered_bc_loss(pi, a, q_demo, q_pi, alpha).backward()

    return model.actor.optimizer.register_step_pre_hook(add_bc_gradient)


def mix_demos_into_batches(model, n_transitions: int, *, fraction: float, seed: int) -> None:
    """RLPD's symmetric sampling (Ball et al. 2023): every batch SAC samples takes ``fraction`` of its
    transitions from the first ``n_transitions`` of the replay buffer (the replayed demos) and the rest from
    the agent's own, uniformly within each. Until the agent has transitions of its own, all come from the
    demos. Replaces the buffer's ``sample`` (its own generator, seeded, so runs repeat)."""
    buf = model.replay_buffer
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    if not 0 < n_transitions < buf.buffer_size:
        raise ValueError(f"n_transitions must be in [1, {buf.buffer_size}), got {n_transitions}")
    rng = np.random.default_rng(seed)

    def sample(batch_size: int, env=None):
        if buf.full:  # the demos would have been overwritten
            raise RuntimeError("the replay buffer wrapped around; give SAC a buffer_size above the run's steps")
        n_demo = int(round(fraction * batch_size)) if buf.pos > n_transitions else batch_size
        demo = rng.integers(0, n_transitions, n_demo)
        own = rng.integers(n_transitions, max(buf.pos, n_transitions + 1), batch_size - n_demo)
        return buf._get_samples(np.concatenate([demo, own]), env=env)

    buf.sample = sample


def layer_norm_critics(model) -> None:
    """RLPD's critic: a LayerNorm after every hidden linear layer of SB3 SAC's Q-networks (and their targets),
    which bounds Q's extrapolation to actions the data never took. Rebuilds the critic's optimizer; call it
    before training."""
    from torch import nn

    policy = model.policy
    for critic in (policy.critic, policy.critic_target):
        for i, q in enumerate(critic.q_networks):
            layers = []
            for layer in q:
                layers.append(layer)
                if isinstance(layer, nn.Linear) and layer is not q[-1]:
                    layers.append(nn.LayerNorm(layer.out_features))
            q_new = nn.Sequential(*layers)
            critic.q_networks[i] = q_new
            critic.add_module(f"qf{i}", q_new)
    policy.critic_target.load_state_dict(policy.critic.state_dict())
    params = [
        p
        for name, p in policy.critic.named_parameters()
        if not (policy.share_features_extractor and "features_extractor" in name)
    ]
    policy.critic.optimizer = policy.optimizer_class(params, lr=model.lr_schedule(1), **policy.optimizer_kwargs)
