"""One APIRouter per resource: health, model, infer, act, rollout."""
