"""How the oracle teaches a DQN: the reward terms its answers make, the replay buffer with the
teacher's actions and the demonstrations, the jump-start's guide and the shield, the losses of
demonstrations and distillation, their decaying schedules, and the taught model built from them."""
