"""The outer loss and its gradient in closed form when the plan is linear in the cost's parameters.

A structured cost's dC/dz is linear in its weights (``RBFCost``: 2 (K w) (z - g) / T_i), and a solver that
takes one step from fixed actions (``linear_in_cost_gradient``: Gauss-Newton without line search, or one
gradient step) moves the actions linearly in dC/dz. Then the planned joints are q = q_0 + Q theta for the
flattened parameters theta, with Q fixed by the demos, and one epoch of the bi-level loop is

    q = q_0 + Q theta -> (z, J) = keypoints and their Jacobians at q -> IRL loss L(z)
    dL/dtheta = Q^T (J^T dL/dz)

a matrix product, one forward kinematics and two more products: no inner graph and no backward pass (the
same loss and gradient as autograd through the inner step, up to the order of the sums; tests check both
in float64). Only the demos' own states (steps 1..T_i) enter: padding has no loss. Q is found once per
training run from the solver itself (its columns are the plans of the unit parameter vectors), so no
solver's algebra is written twice.

Where the plan reaches a joint limit the rollout clamps, q_{t+1} = clamp(q_t + u_t), and q is no longer
linear in theta; the actions still are, u = U theta. Then dq_{t+1} = m_t (dq_t + du_t) with m_t the clamp's
0/1 pass-through, and the backward pass is one recursion over the steps, dL/du_t = m_t (J_{t+1}^T dL/dz_{t+1}
+ dL/du_{t+1}) (summed in closed form, ``_through_passes``), then dL/dtheta = U^T dL/du: again no graph (the
model's ``clamped_joints_and_passes``).
"""

from __future__ import annotations

import torch

from tirl_irl.costs import Cost
from tirl_irl.data import DemoBatch
from tirl_irl.inner import sum_over_later_steps
from tirl_irl.plan import optimise


class LinearPlan:
    """``loss_and_grad()``: the mean IRL loss of the batch and its gradient, left in the parameters'
    ``.grad`` as ``loss.backward()`` would; None (nothing written) where a joint limit is reached and the
    model gives no clamp pass-through, for the caller's general path. Build with ``LinearPlan.build``, which
    returns None where the plan is not linear."""

    def __init__(
        self,
        cost: Cost,
        model,
        batch: DemoBatch,
        joints_map: torch.Tensor,
        real: torch.Tensor,
        actions_map: torch.Tensor | None = None,
    ) -> None:
        self.model = model
        self.params = [p for p in cost.parameters() if p.requires_grad]
        self.joints_map = joints_map  # (S * 7, P): the joints of the S real states per unit of theta
        self.actions_map = actions_map  # (B * T * 7, P): every action per unit of theta (None: no clamp path)
        self.real = real  # (B, T): the demos' own states 1..T_i
        self.start_q = batch.q0
        self.q0 = batch.q0[:, None].expand(-1, batch.n_steps, -1)[real].reshape(-1).contiguous()
        self.target = batch.keypoints[:, 1:][real]  # (S, D)
        # dL/dz of the IRL loss (the mean over demos of the mean over their steps and coordinates)
        per_state = (1.0 / batch.mask.sum(1, keepdim=True)).expand_as(batch.mask)[real]
        self.weight = ((2.0 / (len(batch) * batch.keypoint_dim)) * per_state)[:, None]  # (S, 1)

    @classmethod
    def build(cls, cost: Cost, model, solver, batch: DemoBatch, *, start=None) -> "LinearPlan | None":
        """The closed form for this cost, model, solver and batch, or None where it does not apply."""
        if not (
            getattr(cost, "gradient_linear_in_parameters", False)
            and getattr(solver, "linear_in_cost_gradient", False)
            and getattr(model, "linearise_joints", None) is not None
        ):
            return None
        params = [p for p in cost.parameters() if p.requires_grad]
        real = batch.mask > 0  # (B, T): states 1..T_i

        def plan():  # the actions, and the free rollout's joints q_t - q_0 = u_0 + ... + u_{t-1} of the real states
            u = optimise(
                cost, model, solver, batch.q0, batch.goals, batch.horizons, batch.mask, create_graph=False, start=start
            )[2]
            return u.reshape(-1), torch.cumsum(u, dim=1)[real].reshape(-1)

        with torch.no_grad():
            saved = [p.detach().clone() for p in params]
            now = plan()
            columns = []  # the actions are linear in theta and 0 at theta = 0: the unit vectors' plans are the columns
            try:
                for p in params:
                    p.zero_()
                for p in params:
                    for i in range(p.numel()):
                        p.view(-1)[i] = 1.0
                        columns.append(plan())
                        p.view(-1)[i] = 0.0
            finally:
                for p, v in zip(params, saved):
                    p.copy_(v)
            actions, joints = (torch.stack(c, dim=1) for c in zip(*columns))
            clamps = getattr(model, "clamped_joints_and_passes", None) is not None
            linear = cls(cost, model, batch, joints, real, actions if clamps else None)
            # the plan must be linear in theta: Q theta and U theta reproduce it
            theta = linear._theta()
            for got, want in ((linear.joints_map @ theta, now[1]), (actions @ theta, now[0])):
                if not torch.allclose(got, want, rtol=1e-4, atol=1e-6 * (1 + float(want.abs().max()))):
                    return None
        return linear

    def _theta(self) -> torch.Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self.params])

    @torch.no_grad()
    def loss_and_grad(self) -> torch.Tensor | None:
        theta = self._theta()
        q = torch.addmv(self.q0, self.joints_map, theta).view(-1, 7)
        lin = self.model.linearise_joints(q)
        if lin is None:  # a joint limit: the rollout clamps, which Q theta does not
            if self.actions_map is None:
                return None
            loss, grad = self._through_the_clamp(theta)
        else:
            loss, dz, jac = self._loss(*lin)
            grad = self.joints_map.T @ torch.bmm(dz[:, None], jac).reshape(-1)  # Q^T J^T dL/dz
        self._write(grad)
        return loss

    def _loss(self, z, jac):
        err = z - self.target  # (S, D)
        dz = self.weight * err
        return 0.5 * (dz * err).sum(), dz, jac

    def _through_the_clamp(self, theta):
        B, T = self.real.shape
        u = (self.actions_map @ theta).view(B, T, -1)
        q, passes = self.model.clamped_joints_and_passes(self.start_q, u)
        loss, dz, jac = self._loss(*self.model.linearise_joints(q[:, 1:][self.real], at_limits=True))
        per_state = q.new_zeros(B, T, q.shape[-1])
        per_state[self.real] = torch.bmm(dz[:, None], jac)[:, 0]  # J_t^T dL/dz_t of the real states 1..T
        return loss, self.actions_map.T @ _through_passes(per_state, passes).reshape(-1)

    def _write(self, grad) -> None:
        offset = 0
        for p in self.params:
            g = grad[offset : offset + p.numel()].view_as(p)
            p.grad = g.clone() if p.grad is None else p.grad + g
            offset += p.numel()


def _through_passes(per_state: torch.Tensor, passes: torch.Tensor) -> torch.Tensor:
    """dL/du (B, T, 7) from the joint terms g_t of states 1..T (B, T, 7) and the clamps' pass-through
    (B, T, 7): du_t = passes_t (g_t + du_{t+1}), i.e. the sum of g over t..r-1, r the next step whose clamp
    blocks (or T). As a difference of reverse cumulative sums, with no loop over the steps."""
    B, T, n = per_state.shape
    later = sum_over_later_steps(per_state)  # sum of g over t..T-1
    later = torch.cat([later, later.new_zeros(B, 1, n)], 1)  # and 0 at T
    steps = torch.arange(T, device=passes.device)[None, :, None].expand(B, T, n)
    blocks = torch.where(passes, T, steps)  # the step where a clamp blocks, T elsewhere
    blocks = torch.cat([blocks[:, 1:], blocks.new_full((B, 1, n), T)], 1)  # looking from the step before
    stop = torch.flip(torch.cummin(torch.flip(blocks, [1]), 1).values, [1])  # the next block after t
    return passes * (later[:, :T] - torch.gather(later, 1, stop))
