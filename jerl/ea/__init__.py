from jerl.ea.cem import CEMParams, CEMState, SepCEM

__all__ = ["CEMParams", "CEMState", "SepCEM"]
