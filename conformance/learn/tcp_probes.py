def learn_tcp(*a, **k): raise NotImplementedError
