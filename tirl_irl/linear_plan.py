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
"""

from __future__ import annotations

import torch

from tirl_irl.costs import Cost
from tirl_irl.data import DemoBatch
from tirl_irl.plan import optimise


class LinearPlan:
    """``loss_and_grad()``: the mean IRL loss of the batch and its gradient, left in the parameters'
    ``.grad`` as ``loss.backward()`` would; None (nothing written) where a joint limit is reached, for the
    caller's general path. Build with ``LinearPlan.build``, which returns None where the plan is not linear."""

    def __init__(self, cost: Cost, model, batch: DemoBatch, joints_map: torch.Tensor, real: torch.Tensor) -> None:
        self.model = model
        self.params = [p for p in cost.parameters() if p.requires_grad]
        self.joints_map = joints_map  # (S * 7, P): the joints of the S real states per unit of theta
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

        def joints():  # the free rollout's joints q_t - q_0 = u_0 + ... + u_{t-1} of the real states
            u = optimise(
                cost, model, solver, batch.q0, batch.goals, batch.horizons, batch.mask, create_graph=False, start=start
            )[2]
            return torch.cumsum(u, dim=1)[real].reshape(-1)

        with torch.no_grad():
            saved = [p.detach().clone() for p in params]
            now = joints()
            columns = []  # the actions are linear in theta and 0 at theta = 0: the unit vectors' plans are the columns
            try:
                for p in params:
                    p.zero_()
                for p in params:
                    for i in range(p.numel()):
                        p.view(-1)[i] = 1.0
                        columns.append(joints())
                        p.view(-1)[i] = 0.0
            finally:
                for p, v in zip(params, saved):
                    p.copy_(v)
            plan = cls(cost, model, batch, torch.stack(columns, dim=1), real)
            # the plan must be linear in theta: Q theta reproduces it
            scale = 1e-6 * (1 + float(now.abs().max()))
            if not torch.allclose(plan.joints_map @ plan._theta(), now, rtol=1e-4, atol=scale):
                return None
        return plan

    def _theta(self) -> torch.Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self.params])

    @torch.no_grad()
    def loss_and_grad(self) -> torch.Tensor | None:
        q = torch.addmv(self.q0, self.joints_map, self._theta()).view(-1, 7)
        lin = self.model.linearise_joints(q)
        if lin is None:  # a joint limit: the rollout would clamp, which the linear map does not
            return None
        z, jac = lin
        err = z - self.target  # (S, D)
        dz = self.weight * err
        loss = 0.5 * (dz * err).sum()
        grad = self.joints_map.T @ torch.bmm(dz[:, None], jac).reshape(-1)  # Q^T J^T dL/dz
        offset = 0
        for p in self.params:
            g = grad[offset : offset + p.numel()].view_as(p)
            p.grad = g.clone() if p.grad is None else p.grad + g
            offset += p.numel()
        return loss
